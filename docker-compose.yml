# A shared deployment: PostgreSQL, the web app, and as many workers as you like.
#   export OVERSEER_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))')
#   export POSTGRES_PASSWORD=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))')
#   docker compose up --scale worker=4
# then open http://127.0.0.1:8000/signin?token=$OVERSEER_TOKEN (the admin), and give each person
# their own token:  docker compose exec web overseer add-overseer "Ada Lovelace"
# Workers may also run on other machines: `overseer worker --concurrency N` with the same
# OVERSEER_DATABASE_URL. A killed worker's run is taken over once its lease (OVERSEER_LEASE_S) ends.
x-database-url: &database-url postgresql+psycopg://overseer:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@db:5432/overseer

services:
  db:
    image: postgres:15-bookworm
    environment:
      POSTGRES_USER: overseer
      POSTGRES_DB: overseer
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - overseer-db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U overseer -d overseer"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  web:
    build: .
    image: overseer:latest
    # Serves the pages and the API; migrates the database at start (the workers wait for it).
    command: ["overseer", "serve", "--no-worker"]
    environment:
      OVERSEER_TOKEN: ${OVERSEER_TOKEN:?set OVERSEER_TOKEN (16+ characters)}
      OVERSEER_DATABASE_URL: *database-url
      OVERSEER_HOST: 0.0.0.0
      OVERSEER_PORT: "8000"
    ports:
      - "127.0.0.1:8000:8000"  # loopback on the host unless you change it
    depends_on:
      db:
        condition: service_healthy
    # Healthy while the database answers (/readyz); /healthz is the process alone.
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz')"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  worker:
    image: overseer:latest
    # Scalable: no name, no port. Each claims queued runs; `--concurrency N` drives N at once.
    command: ["overseer", "worker", "--no-migrate"]
    environment:
      OVERSEER_DATABASE_URL: *database-url
      OVERSEER_LEASE_S: "15"
    depends_on:
      web:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "overseer", "check-database"]
      interval: 30s
      timeout: 10s
      retries: 3
    restart: unless-stopped

volumes:
  overseer-db:

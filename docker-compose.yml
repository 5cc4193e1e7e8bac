# The web app and one worker, sharing the SQLite database on a volume.
#   OVERSEER_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))') docker compose up
# then open http://127.0.0.1:8000/signin?token=$OVERSEER_TOKEN
services:
  web:
    build: .
    image: overseer:latest
    command: ["overseer", "serve", "--no-worker"]
    environment:
      OVERSEER_TOKEN: ${OVERSEER_TOKEN:?set OVERSEER_TOKEN (16+ characters)}
      OVERSEER_DATABASE_URL: sqlite:////data/overseer.sqlite
      OVERSEER_HOST: 0.0.0.0
      OVERSEER_PORT: "8000"
    ports:
      - "127.0.0.1:8000:8000"  # loopback on the host unless you change it
    volumes:
      - overseer-data:/data
    restart: unless-stopped

  worker:
    image: overseer:latest
    command: ["overseer", "worker"]
    environment:
      OVERSEER_DATABASE_URL: sqlite:////data/overseer.sqlite
    volumes:
      - overseer-data:/data
    depends_on:
      web:
        condition: service_healthy
    # A restarted worker resumes its run from the stored decisions.
    restart: unless-stopped

volumes:
  overseer-data:

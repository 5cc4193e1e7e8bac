# The Overseer web app and worker: `docker compose up` (see docker-compose.yml).
FROM node:20-bookworm-slim AS frontend
WORKDIR /build
COPY package.json package-lock.json ./
RUN npm ci --no-audit --no-fund

FROM python:3.11-slim-bookworm
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /srv/overseer
# The CPU build of torch first: a bare requirement would pull a multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY app ./app
COPY trainer ./trainer
COPY templates ./templates
COPY static ./static
COPY migrations ./migrations
COPY alembic.ini ./
COPY --from=frontend /build/node_modules/htmx.org/dist ./node_modules/htmx.org/dist
COPY --from=frontend /build/node_modules/swagger-ui-dist ./node_modules/swagger-ui-dist
# Editable, so the app finds its templates, static files and migrations beside the code.
RUN pip install -e . && useradd --create-home overseer && mkdir /data && chown overseer /data
USER overseer
ENV OVERSEER_DATABASE_URL=sqlite:////data/overseer.sqlite OVERSEER_HOST=0.0.0.0 OVERSEER_PORT=8000
VOLUME /data
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"
CMD ["overseer", "serve", "--no-worker"]

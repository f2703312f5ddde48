# A lab deployment: PostgreSQL, the API server (no embedded workers) and one worker per rig, sharing the
# database and the archive volume. Secrets come from the environment (.env); placeholders are refused.
#   cp .env.example .env && $EDITOR .env      # set POSTGRES_PASSWORD
#   docker compose up -d
#   docker compose run --rm api btfscan keys create --role admin
# The archive in object storage instead (MinIO here; any S3-compatible storage by AWS_ENDPOINT_URL): in .env
#   COMPOSE_PROFILES=s3  BTFSCAN_ARCHIVE=s3://btfscan/archive  MINIO_ROOT_USER=...  MINIO_ROOT_PASSWORD=...
# (the server and workers wait, restarting, until the bucket answers; docs/how-to/several-rigs.md)
# The lab reaches it by HTTPS at BTFSCAN_HOST through `proxy` (Caddy: the lab's certificate or its internal CA,
# deploy/Caddyfile); the API's own port is open on this host's loopback only, so keys never cross the network
# in clear.
x-btfscan: &btfscan
  build: .
  image: btfscan:latest
  environment:
    BTFSCAN_DATABASE_URL: postgresql+psycopg://btfscan:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@db:5432/btfscan
    BTFSCAN_ARCHIVE: ${BTFSCAN_ARCHIVE:-/archive}
    BTFSCAN_ARCHIVE_CACHE: /archive/.s3-working-copy
    AWS_ENDPOINT_URL: ${AWS_ENDPOINT_URL:-http://minio:9000}
    AWS_ACCESS_KEY_ID: ${MINIO_ROOT_USER:-btfscan}
    AWS_SECRET_ACCESS_KEY: ${MINIO_ROOT_PASSWORD:-}
    AWS_REGION: ${AWS_REGION:-us-east-1}
    BTFSCAN_CONFIG: /config/rigs.toml
    BTFSCAN_REQUIRE_SECRETS: "1"
    BTFSCAN_FORWARDED_ALLOW_IPS: 172.28.0.10  # the proxy's address: no one else's forwarded headers count
  volumes:
    - archive:/archive
    - ./deploy/rigs.toml:/config/rigs.toml:ro
  restart: unless-stopped

services:
  db:
    image: postgres:16-bookworm
    environment:
      POSTGRES_USER: btfscan
      POSTGRES_DB: btfscan
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "btfscan", "-d", "btfscan"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  migrate:
    <<: *btfscan
    command: ["btfscan", "db", "upgrade"]
    restart: "no"
    depends_on:
      db:
        condition: service_healthy

  api:
    <<: *btfscan
    command: ["btfscan", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-workers"]
    ports:
      - "127.0.0.1:${BTFSCAN_PORT:-8000}:8000"  # this host only: the lab comes through the proxy
    depends_on:
      migrate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 5

  worker-sim:
    <<: *btfscan
    command: ["btfscan", "worker", "--rig", "sim", "--config", "/config/rigs.toml"]
    depends_on:
      migrate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "btfscan", "worker", "--rig", "sim", "--config", "/config/rigs.toml", "--health", "15"]
      interval: 15s
      timeout: 10s
      retries: 3

  proxy:  # TLS in front of the API
    image: caddy:2
    environment:
      BTFSCAN_HOST: ${BTFSCAN_HOST:-btfscan.lab.internal}
      BTFSCAN_TLS: ${BTFSCAN_TLS:-internal}
    ports:
      - "443:443"
      - "80:80"  # only to redirect to https
    volumes:
      - ./deploy/Caddyfile:/etc/caddy/Caddyfile:ro
      - ./deploy/certs:/certs:ro
      - caddy:/data
    networks:
      default:
        ipv4_address: 172.28.0.10
    depends_on:
      api:
        condition: service_healthy
    restart: unless-stopped

  minio:  # the archive's bucket (profile s3)
    image: minio/minio:latest
    profiles: [s3]
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:-btfscan}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-}  # MinIO refuses to start on one under 8 characters
    volumes:
      - objects:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  bucket:  # makes the bucket once (profile s3)
    image: minio/mc:latest
    profiles: [s3]
    entrypoint: ["sh", "-c", "mc alias set lab http://minio:9000 \"$$MINIO_ROOT_USER\" \"$$MINIO_ROOT_PASSWORD\" && mc mb --ignore-existing lab/btfscan"]
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:-btfscan}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-}
    depends_on:
      minio:
        condition: service_healthy
    restart: "no"

volumes:
  pgdata:
  archive:
  objects:
  caddy:

networks:
  default:
    ipam:
      config:
        - subnet: 172.28.0.0/24

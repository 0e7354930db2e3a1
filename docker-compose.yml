# The oversight service with its database and data folder (checkpoints, Blockers) on a named volume.
# `docker compose up` then: API and docs on http://localhost:8000, the 3D oversight view on http://localhost:8080,
# on the embedded SQLite file.
#
# On PostgreSQL instead (the official image, its data on a volume of its own):
#   MBHI_POSTGRES_PASSWORD=... docker compose --profile postgres up mbhi-postgres
# on the same ports (add "--workers", "N" to its command for N API processes; each job still runs once).
x-mbhi: &mbhi
  build: .
  image: mbhi:latest
  healthcheck:
    test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/api/health')"]
    interval: 30s
    timeout: 5s
    retries: 3
  init: true                # reaps job processes left behind by a stopped worker
  stop_grace_period: 30s    # running jobs checkpoint on SIGTERM before they are killed
  restart: unless-stopped

services:
  mbhi:
    <<: *mbhi
    command: ["mbhi", "serve", "--host", "0.0.0.0", "--db", "sqlite:////data/mbhi.db", "--data-dir", "/data/files"]
    ports:
      - "8000:8000"
      - "8080:8080"
    volumes:
      - mbhi-data:/data

  postgres:
    profiles: ["postgres"]
    image: postgres:16
    environment:
      POSTGRES_USER: mbhi
      POSTGRES_PASSWORD: ${MBHI_POSTGRES_PASSWORD:-mbhi}
      POSTGRES_DB: mbhi
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "mbhi", "-d", "mbhi"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  mbhi-postgres:
    <<: *mbhi
    profiles: ["postgres"]
    command: ["mbhi", "serve", "--host", "0.0.0.0", "--data-dir", "/data/files"]
    environment:
      MBHI_DATABASE_URL: postgresql+psycopg://mbhi:${MBHI_POSTGRES_PASSWORD:-mbhi}@postgres:5432/mbhi
    ports:
      - "8000:8000"
      - "8080:8080"
    volumes:
      - mbhi-data:/data
    depends_on:
      postgres:
        condition: service_healthy

volumes:
  mbhi-data:
  postgres-data:

# The oversight service with its database and data folder (checkpoints, Blockers) on a named volume.
# `docker compose up` then: API and docs on http://localhost:8000, the 3D oversight view on http://localhost:8080.
# For PostgreSQL instead of the embedded SQLite, set MBHI_DATABASE_URL (any SQLAlchemy URL).
services:
  mbhi:
    build: .
    image: mbhi:latest
    command: ["mbhi", "serve", "--host", "0.0.0.0", "--db", "sqlite:////data/mbhi.db", "--data-dir", "/data/files"]
    ports:
      - "8000:8000"
      - "8080:8080"
    volumes:
      - mbhi-data:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/api/health')"]
      interval: 30s
      timeout: 5s
      retries: 3
    init: true                # reaps job processes left behind by a stopped worker
    stop_grace_period: 30s    # running jobs checkpoint on SIGTERM before they are killed
    restart: unless-stopped

volumes:
  mbhi-data:

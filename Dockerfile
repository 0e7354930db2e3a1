# The MBHI oversight service: REST API on :8000, the viser 3D view on :8080.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app

# The CPU build of torch first, so that the project's own range does not pull a CUDA build.
RUN pip install --index-url https://download.pytorch.org/whl/cpu "torch>=2.2,<2.14"

COPY pyproject.toml README.md ./
COPY core core
COPY envs envs
COPY server server
COPY labeling_ui labeling_ui
COPY migrations migrations
COPY mbhi mbhi
COPY benchmarks benchmarks
RUN pip install ".[postgres]"  # psycopg 3 too: the compose profile "postgres" serves on PostgreSQL

VOLUME ["/data"]
EXPOSE 8000 8080
CMD ["mbhi", "serve", "--host", "0.0.0.0", "--db", "sqlite:////data/mbhi.db", "--data-dir", "/data/files"]

"""The deployment files agree with the command line they start."""

import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_compose_runs_the_service_with_a_volume_for_its_data():
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    service = compose["services"]["mbhi"]
    command = service["command"]
    assert command[:2] == ["mbhi", "serve"]
    data_mount = next(v for v in service["volumes"] if v.endswith(":/data"))
    assert data_mount.split(":")[0] in compose["volumes"]
    db_url = command[command.index("--db") + 1]
    data_dir = command[command.index("--data-dir") + 1]
    assert db_url.startswith("sqlite:////data/") and data_dir.startswith("/data/")
    assert {"8000:8000", "8080:8080"} <= set(service["ports"])


def test_dockerfile_installs_every_package_the_distribution_ships():
    """Every package pyproject.toml's find includes (``benchmarks`` too: ``mbhi bench`` runs it)."""
    dockerfile = (ROOT / "Dockerfile").read_text()
    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    packages = [name.rstrip("*") for name in find["include"]]
    assert {"core", "envs", "server", "labeling_ui", "migrations", "mbhi", "benchmarks"} <= set(packages)
    for package in packages:
        assert f"COPY {package} {package}" in dockerfile


def test_compose_offers_postgresql_behind_a_profile_and_stays_on_sqlite_by_default():
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    assert "profiles" not in services["mbhi"]  # `docker compose up` alone: the SQLite service
    postgres, served = services["postgres"], services["mbhi-postgres"]
    assert postgres["profiles"] == served["profiles"] == ["postgres"]
    assert postgres["image"].startswith("postgres:") and postgres["environment"]["POSTGRES_DB"] == "mbhi"
    assert any(v.endswith(":/var/lib/postgresql/data") for v in postgres["volumes"])
    url = served["environment"]["MBHI_DATABASE_URL"]
    assert url.startswith("postgresql+psycopg://mbhi:") and url.endswith("@postgres:5432/mbhi")
    assert served["command"][:2] == ["mbhi", "serve"] and "--db" not in served["command"]
    assert served["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert 'pip install ".[postgres]"' in (ROOT / "Dockerfile").read_text()  # the image has psycopg 3

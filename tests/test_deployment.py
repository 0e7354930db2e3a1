"""The deployment files agree with the command line they start."""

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
    dockerfile = (ROOT / "Dockerfile").read_text()
    for package in ("core", "envs", "server", "labeling_ui", "migrations", "mbhi"):
        assert f"COPY {package} {package}" in dockerfile

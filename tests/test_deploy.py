"""The deployment files against the applications they run: what CI can check without a Docker engine.

docker-compose (Debian's) validates the compose file, Caddy adapts its Caddyfile and promtool checks the Prometheus
files; everything compared (settings, ports, health routes, proxy routes, metric names) is read from the code."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml
from apps import app_of, route_paths
from stack import caddy_buffering

from case_service.metrics import CaseMetrics
from case_service.settings import Settings as CaseSettings
from render_service.metrics import Metrics as RenderMetrics
from render_service.settings import Settings as RenderSettings
from stereotax_proto.server import UVICORN_ARGS

ROOT = Path(__file__).resolve().parents[1]
COMPOSE_FILE = ROOT / "docker-compose.yml"
COMPOSE: dict[str, Any] = yaml.safe_load(COMPOSE_FILE.read_text())
SERVICES: dict[str, Any] = COMPOSE["services"]
REQUIRED = dict(re.findall(r"\$\{(\w+):\?([^}]*)\}", COMPOSE_FILE.read_text()))
ALL_VARS = set(re.findall(r"\$\{(\w+)", COMPOSE_FILE.read_text()))
FILLED = {"STEREOTAX_SITE": "stereotax.hospital.lan", "STEREOTAX_ADMIN_TOKEN": "0123456789abcdef0123456789abcdef",
          "REDIS_PASSWORD": "redis-secret-0123", "GRAFANA_ADMIN_PASSWORD": "grafana-secret-0123"}  # fmt: skip
APPS = {"case-service": ("case_service.app", CaseSettings), "render-service": ("render_service.app", RenderSettings),
        "render-service-cpu": ("render_service.app", RenderSettings)}  # fmt: skip
OPS_ROUTES = {
    "/healthz",
    "/readyz",
    "/healthz/details",
    "/metrics",
    "/docs",
    "/docs/oauth2-redirect",
    "/docs/static/*",
    "/redoc",
    "/openapi.json",
}  # not public


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is missing: ./dev.sh setup installs it (Debian package)")
    return path


def env_file(tmp: Path, values: dict[str, str]) -> Path:
    """The .env.example with some values filled in, as ops would write it."""
    lines = []
    for line in (ROOT / ".env.example").read_text().splitlines():
        key = line.split("=", 1)[0]
        lines.append(f"{key}={values[key]}" if not line.startswith("#") and key in values else line)
    path = tmp / "env"
    path.write_text("\n".join(lines) + "\n")
    return path


def compose(env: Path, *args: str) -> subprocess.CompletedProcess[str]:
    # Only PATH and HOME: no STEREOTAX_* variable of the test environment may fill in for the file.
    clean = {"PATH": os.environ["PATH"], "HOME": str(env.parent)}
    cmd = [
        tool("docker-compose"),
        "--project-directory",
        str(ROOT),
        "-f",
        str(COMPOSE_FILE),
        "--env-file",
        str(env),
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, env=clean, timeout=60)


def test_compose_file_validates_with_every_profile(tmp_path: Path) -> None:
    r = compose(env_file(tmp_path, FILLED | {"COMPOSE_PROFILES": "gpu,cpu,turn"}), "config", "-q")
    assert r.returncode == 0, r.stderr
    r = compose(env_file(tmp_path, FILLED), "config")
    resolved = yaml.safe_load(r.stdout)["services"]
    assert (
        resolved["case-service"]["environment"]["STEREOTAX_REDIS_URL"] == "redis://:redis-secret-0123@127.0.0.1:6379/0"
    )


@pytest.mark.parametrize("missing", sorted(REQUIRED))
def test_a_missing_secret_stops_the_start_and_says_which(tmp_path: Path, missing: str) -> None:
    """.env.example leaves every secret empty; each one left out stops `config` with its own message."""
    r = compose(env_file(tmp_path, {k: v for k, v in FILLED.items() if k != missing}), "config", "-q")
    assert r.returncode != 0
    assert REQUIRED[missing] in r.stderr, r.stderr


def test_env_example_names_every_variable_the_compose_file_uses() -> None:
    names = {
        line.split("=", 1)[0]
        for line in (ROOT / ".env.example").read_text().splitlines()
        if "=" in line and not line.startswith("#")
    }
    assert names >= ALL_VARS, f"not in .env.example: {sorted(ALL_VARS - names)}"
    assert set(REQUIRED) <= set(FILLED), "the test fills in every required variable"


def command_port(service: dict[str, Any], module: str) -> tuple[str, int]:
    cmd = service["command"]
    assert cmd[:2] == ["uvicorn", f"{module}:app"], cmd
    assert " ".join(UVICORN_ARGS) in " ".join(cmd), f"{module}: started without the header timeout protocol: {cmd}"
    return cmd[cmd.index("--host") + 1], int(cmd[cmd.index("--port") + 1])


def health_url(test: list[str] | str) -> tuple[int, str]:
    text = " ".join(test) if isinstance(test, list) else test
    m = re.search(r"http://127\.0\.0\.1:(\d+)(/[\w/.-]*)", text)
    assert m, f"no health URL in {text!r}"
    return int(m.group(1)), m.group(2)


@pytest.fixture(scope="module")
def settings_env() -> dict[str, str]:
    return {"STEREOTAX_DATA_DIR": "/tmp/unused", "STEREOTAX_ADMIN_TOKEN": FILLED["STEREOTAX_ADMIN_TOKEN"]}


@pytest.mark.parametrize("name", sorted(APPS))
def test_each_service_runs_its_app_with_settings_it_has(name: str, monkeypatch: pytest.MonkeyPatch,
                                                       settings_env: dict[str, str]) -> None:  # fmt: skip
    """Every STEREOTAX_* variable the service is given is a setting of its app; the command runs that app; the
    healthcheck asks the port it listens on for a route the app has; the Dockerfile says the same."""
    module, settings = APPS[name]
    service = SERVICES[name]
    for key in service["environment"]:
        if key.startswith("STEREOTAX_"):
            assert key[len("STEREOTAX_") :].lower() in settings.model_fields, (
                f"{name}: {key} is no setting of {settings}"
            )
    host, port = command_port(service, module)
    assert host == "127.0.0.1" and service["network_mode"] == "host"
    for key, value in settings_env.items():
        monkeypatch.setenv(key, value)
    paths = route_paths(app_of(module))
    hport, hpath = health_url(service["healthcheck"]["test"])
    assert hport == port and hpath in paths, f"{name}: healthcheck {hport}{hpath}; app routes {sorted(paths)}"
    dockerfile = (ROOT / service["build"]["dockerfile"]).read_text()
    dport, dpath = health_url(dockerfile.split("HEALTHCHECK", 1)[1])
    assert (dport, dpath in paths) == (port, True), f"{name}: Dockerfile HEALTHCHECK {dport}{dpath}"
    assert f'"{module}:app"' in dockerfile and f'"--port", "{port}"' in dockerfile
    assert "/metrics" in paths, f"{name} is scraped by Prometheus"


def test_the_gpu_profile_gets_the_gpu_for_egl_and_nvenc_and_the_cpu_profile_none() -> None:
    gpu, cpu = SERVICES["render-service"], SERVICES["render-service-cpu"]
    assert gpu["profiles"] == ["gpu"] and cpu["profiles"] == ["cpu"]
    devices = gpu["deploy"]["resources"]["reservations"]["devices"]
    assert devices[0]["driver"] == "nvidia" and {"gpu", "graphics", "video"} <= set(devices[0]["capabilities"])
    assert {"graphics", "video"} <= set(gpu["environment"]["NVIDIA_DRIVER_CAPABILITIES"].split(","))
    assert "deploy" not in cpu and cpu["environment"]["STEREOTAX_HARDWARE_ENCODER"] == "false"
    for svc in (gpu, cpu):
        assert svc["shm_size"] == "1gb", "frames go through /dev/shm"
    assert "10_nvidia.json" in (ROOT / "deploy/render-service.Dockerfile").read_text(), "the glvnd EGL vendor file"
    redis = " ".join(SERVICES["redis"]["command"])
    assert "--appendonly yes" in redis and "redis-data:/data" in SERVICES["redis"]["volumes"]


# ---------------------------------------------------------------- the TLS proxy, through Caddy's own adapter


def caddy_routes(tmp: Path) -> list[dict[str, Any]]:
    env = {"PATH": os.environ["PATH"], "HOME": str(tmp), "STEREOTAX_SITE": "stx.lan", "STEREOTAX_TLS": "internal"}
    env |= caddy_buffering(tool("caddy"))
    r = subprocess.run([tool("caddy"), "adapt", "--config", str(ROOT / "deploy/Caddyfile"), "--adapter", "caddyfile"],
                       capture_output=True, text=True, env=env, timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    server = json.loads(r.stdout)["apps"]["http"]["servers"]["srv0"]
    assert server["listen"] == [":443"]
    ns = 1_000_000_000
    assert server["read_header_timeout"] == 10 * ns and server["idle_timeout"] == 120 * ns, "slow-client timeouts"
    routes: list[dict[str, Any]] = server["routes"][0]["handle"][0]["routes"]
    return routes


def matches(matcher_sets: list[dict[str, Any]] | None, path: str) -> bool:
    """Caddy's semantics: any matcher set; within one, every matcher; `not` excludes any of its sets."""
    if not matcher_sets:
        return True

    def one(m: dict[str, Any]) -> bool:
        ok = True
        if "path" in m:
            ok &= any(path == p or (p.endswith("*") and path.startswith(p[:-1])) for p in m["path"])
        if "path_regexp" in m:
            ok &= re.search(m["path_regexp"]["pattern"], path) is not None
        if "not" in m:
            ok &= not any(one(n) for n in m["not"])
        return ok

    return any(one(m) for m in matcher_sets)


def upstream(routes: list[dict[str, Any]], path: str) -> str:
    """Where the proxy sends a path: the dial address, or the status of a static response."""
    for route in routes:
        if not matches(route.get("match"), path):
            continue
        for handler in route["handle"]:
            if handler["handler"] == "subroute":
                return upstream(handler["routes"], path)
            if handler["handler"] == "reverse_proxy":
                return str(handler["upstreams"][0]["dial"])
            if handler["handler"] == "static_response":
                return str(handler["status_code"])
    return "none"


def sample(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "x1", path).replace("/*", "/index.html")


def test_the_proxy_sends_every_route_to_the_service_that_has_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               settings_env: dict[str, str]) -> None:  # fmt: skip
    """Each app's public routes reach that app through the proxy; the render service's forwarded case reads go
    to the case service itself; health and metrics routes are not public."""
    for key, value in settings_env.items():
        monkeypatch.setenv(key, value)
    routes = caddy_routes(tmp_path)
    case_port, render_port = command_port(SERVICES["case-service"], "case_service.app")[1], command_port(SERVICES["render-service"], "render_service.app")[1]  # fmt: skip
    case_paths, render_paths = route_paths(app_of("case_service.app")), route_paths(app_of("render_service.app"))
    wrong = []
    for paths, port in ((case_paths, case_port), (render_paths, render_port)):
        for path in paths:
            want = "404" if path in OPS_ROUTES else f"127.0.0.1:{case_port if path in case_paths else port}"
            got = upstream(routes, sample(path))
            if got != want:
                wrong.append(f"{path}: {got}, want {want}")
    assert not wrong, wrong
    assert {"/api/v1/sessions/{session_id}/offer", "/api/v1/cases/{case_id}/snapshot.png", "/workstation"} <= set(
        render_paths
    )
    assert upstream(routes, "/clients/shared/quat.js") == f"127.0.0.1:{render_port}"  # mounted at start-up
    assert upstream(routes, "/grafana/d/stereotax") == "127.0.0.1:3000"
    assert upstream(routes, "/anything-else") == "404"


# ---------------------------------------------------------------- Prometheus and Grafana


def exported() -> set[str]:
    """Every series name the two services can export (from their registries, as the client library names them)."""
    names = set()
    for registry in (CaseMetrics().registry, RenderMetrics().registry):
        for family in registry.collect():
            suffixes = {"counter": ["_total"], "histogram": ["_bucket", "_sum", "_count"]}.get(family.type, [""])
            names.update(family.name + s for s in suffixes)
    return names


PROMQL_WORDS = {"by", "without", "on", "ignoring", "group_left", "group_right", "and", "or", "unless", "bool", "offset"}


def metric_names(expr: str) -> set[str]:
    """Series names in a PromQL expression: identifiers that are not functions, keywords, labels or durations."""
    text = re.sub(r'"[^"]*"', "", expr)
    text = re.sub(r"\{[^}]*\}", "", text)  # label matchers
    text = re.sub(r"\b(by|without|on|ignoring)\s*\([^)]*\)", "", text)  # grouping labels
    text = re.sub(r"\[[^\]]*\]", "", text)  # ranges
    found = re.findall(r"\b([a-zA-Z_:][a-zA-Z0-9_:]*)\b(?!\s*\()", text)
    return {n for n in found if n not in PROMQL_WORDS and not re.fullmatch(r"\d.*|e", n)}


def known(name: str) -> bool:
    return name in exported() or name == "up" or name.startswith("DCGM_FI_")


def test_prometheus_config_and_rules_are_valid_and_use_exported_metrics(tmp_path: Path) -> None:
    promtool = tool("promtool")
    config = tmp_path / "prometheus.yml"
    config.write_text(
        (ROOT / "deploy/prometheus/prometheus.yml")
        .read_text()
        .replace("/etc/prometheus/", f"{ROOT}/deploy/prometheus/")
    )
    for args in (["check", "config", str(config)], ["check", "rules", str(ROOT / "deploy/prometheus/alerts.yml")]):
        r = subprocess.run([promtool, *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
    rules = yaml.safe_load((ROOT / "deploy/prometheus/alerts.yml").read_text())["groups"][0]["rules"]
    used = {n for rule in rules for n in metric_names(rule["expr"])}
    assert {n for n in used if not known(n)} == set(), f"rules name metrics nobody exports: {used}"
    wanted = {"stereotax_frame_render_seconds_bucket", "stereotax_frames_dropped_total", "stereotax_worker_restarts", "stereotax_redis_up"}  # fmt: skip
    assert wanted <= used, f"alerts for frame time p99, dropped frames, worker restarts and Redis down: {used}"
    scrape = yaml.safe_load((ROOT / "deploy/prometheus/prometheus.yml").read_text())["scrape_configs"]
    targets = {job["job_name"]: job["static_configs"][0]["targets"][0] for job in scrape}
    for name, module in (("case-service", "case_service.app"), ("render-service", "render_service.app")):
        assert targets[name] == f"127.0.0.1:{command_port(SERVICES[name], module)[1]}"
    assert targets["gpu"] == SERVICES["gpu-metrics"]["command"][1]


def test_grafana_dashboard_queries_exported_metrics() -> None:
    dashboard = json.loads((ROOT / "deploy/grafana/dashboards/stereotax.json").read_text())
    exprs = [t["expr"] for panel in dashboard["panels"] for t in panel["targets"]]
    used = {n for e in exprs for n in metric_names(e)}
    assert {n for n in used if not known(n)} == set(), used
    titles = " ".join(p["title"].lower() for p in dashboard["panels"])
    for topic in (
        "sessions",
        "frames per second",
        "pose → frame",
        "render time",
        "encode time",
        "gpu memory",
        "frame stages",
        "by path",
    ):
        assert topic in titles, topic
    provisioning = yaml.safe_load((ROOT / "deploy/grafana/provisioning/dashboards/stereotax.yml").read_text())
    mounted = {v.split(":")[1] for v in SERVICES["grafana"]["volumes"]}
    assert provisioning["providers"][0]["options"]["path"] in mounted


# ---------------------------------------------------------------- images


def test_images_are_pinned_small_and_unprivileged() -> None:
    for name, service in SERVICES.items():
        image = service.get("image", "")
        tag = image.rsplit(":", 1)[-1] if ":" in image else ""
        assert re.search(r"\d", tag) and tag != "latest", f"{name}: image {image!r} is not pinned to a version"
    for dockerfile in sorted((ROOT / "deploy").glob("*.Dockerfile")):
        text = dockerfile.read_text()
        stages = re.split(r"^FROM ", text, flags=re.M)[1:]
        for stage in stages:
            base = stage.split()[0]
            assert re.search(r":\d[\w.-]*", base) and "latest" not in base, f"{dockerfile.name}: FROM {base}"
        final = stages[-1]
        assert re.search(r"^USER (?!root|0\b)\S+", final, flags=re.M), f"{dockerfile.name}: final stage runs as root"
        assert "HEALTHCHECK" in final, dockerfile.name
        assert not re.search(r"\b(gcc|g\+\+|build-essential|make)\b", final), (
            f"{dockerfile.name}: compilers in the final image"
        )
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert {".git", ".venv", ".env", "clients/node_modules"} <= set(ignored)

"""Static checks of deploy/ (no Docker engine here): the compose file's structure against the compose
spec keys this project uses, pinned images, that every command and healthcheck is a real `hiermap`
command line, that every Zenoh config parses and is consistent with the users file and the ACL,
that environment variables are settings the services read, and that volumes exist in the repo.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import pkgutil
import re
from pathlib import Path

import pytest
import yaml

zenoh = pytest.importorskip("zenoh")

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
COMPOSE = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())
SERVICES: dict = COMPOSE["services"]
ZENOH_VERSION = importlib.metadata.version("eclipse-zenoh")
USERS = dict(line.split(":", 1) for line in (DEPLOY / "zenoh" / "users.txt").read_text().split())

# keys of the compose specification (https://github.com/compose-spec/compose-spec, spec.md)
TOP_KEYS = {"version", "name", "services", "networks", "volumes", "configs", "secrets", "include"}
SERVICE_KEYS = {
    "image",
    "build",
    "command",
    "entrypoint",
    "environment",
    "env_file",
    "volumes",
    "ports",
    "expose",
    "depends_on",
    "healthcheck",
    "restart",
    "profiles",
    "networks",
    "container_name",
    "user",
    "working_dir",
    "labels",
    "deploy",
    "secrets",
    "configs",
    "logging",
    "extra_hosts",
    "hostname",
    "init",
    "stop_grace_period",
    "stop_signal",
    "tmpfs",
    "ulimits",
    "read_only",
    "shm_size",
    "devices",
    "network_mode",
    "platform",
    "pull_policy",
    "scale",
    "stdin_open",
    "tty",
    "cap_add",
    "cap_drop",
    "security_opt",
}
HEALTH_KEYS = {"test", "interval", "timeout", "retries", "start_period", "start_interval", "disable"}
CONDITIONS = {"service_started", "service_healthy", "service_completed_successfully"}
DURATION = re.compile(r"^(\d+(us|ms|s|m|h))+$")


def _hiermap_services() -> dict[str, dict]:
    return {n: s for n, s in SERVICES.items() if "build" in s}


def _env(spec: dict) -> dict[str, str]:
    env = spec.get("environment") or {}
    return dict(env) if isinstance(env, dict) else dict(e.split("=", 1) for e in env)


def _default(value: str) -> str:
    """`${VAR:-default}` -> default (what the file means with nothing set)."""
    return re.sub(r"\$\{[A-Za-z_][A-Za-z0-9_]*:-([^}]*)\}", r"\1", value)


def test_structure_uses_only_compose_spec_keys() -> None:
    assert {k for k in COMPOSE if not k.startswith("x-")} <= TOP_KEYS
    for name, spec in SERVICES.items():
        assert set(spec) <= SERVICE_KEYS, (name, set(spec) - SERVICE_KEYS)
        assert spec.get("restart", "no") in {"no", "always", "on-failure", "unless-stopped"}, name
        for dep, cond in (spec.get("depends_on") or {}).items():
            assert dep in SERVICES and cond["condition"] in CONDITIONS, (name, dep)
        health = spec.get("healthcheck")
        if health:
            assert set(health) <= HEALTH_KEYS, name
            assert health.get("disable") or health["test"][0] == "CMD", name
            for key in ("interval", "timeout", "start_period"):
                assert key not in health or DURATION.match(health[key]), (name, key)
        for volume in spec.get("volumes") or []:
            source = volume.split(":")[0]
            assert source.startswith(".") or source in (COMPOSE.get("volumes") or {}), (name, volume)
        assert DURATION.match(spec.get("stop_grace_period", "10s")), name
    # every long-running stage is health-checked, restarted on failure and waits for the router;
    # a check (x-hiermap.checks: one-shot, its exit 0 completes the scenario) is neither
    checks = COMPOSE["x-hiermap"]["checks"]
    assert checks and set(checks) <= set(SERVICES)
    for name in checks:
        spec = SERVICES[name]
        assert spec["restart"] == "no" and spec["healthcheck"]["disable"], name
        assert spec["depends_on"]["router"], name
        assert "profiles" not in spec, name  # part of `up`: `docker compose up --exit-code-from <check>`
    for name, spec in _hiermap_services().items():
        if "tools" in (spec.get("profiles") or []) or name in checks:
            continue
        assert spec["restart"] == "on-failure" and spec["depends_on"]["router"], name
        assert spec["healthcheck"]["test"][1:3] == ["hiermap", "healthcheck"], name


def test_images_are_pinned_to_the_installed_zenoh_and_the_repo_build() -> None:
    assert SERVICES["router"]["image"] == f"eclipse/zenoh:{ZENOH_VERSION}"
    assert SERVICES["router"]["command"] == ["-c", "/etc/zenoh/router.json5"]
    version = importlib.metadata.version("hiermap")
    for name, spec in _hiermap_services().items():
        assert spec["image"] == f"hiermap:{version}", name
        assert (
            DEPLOY / spec["build"]["context"] / spec["build"]["dockerfile"]
        ).resolve() == DEPLOY / "Dockerfile"
    assert set(SERVICES) - set(_hiermap_services()) == {"router"}


def test_dockerfile_installs_the_project_with_hiermap_as_entrypoint() -> None:
    text = (DEPLOY / "Dockerfile").read_text()
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#")]
    assert lines[0] == "FROM python:3.11-slim"
    for package in ("pyproject.toml", "hiermap", "schemas", "services"):
        assert re.search(rf"^COPY {package}\b", text, re.M), package
    assert re.search(r"pip install \.(\s|$)", text)
    assert 'ENTRYPOINT ["hiermap"]' in lines
    assert re.search(r"^USER \w+", text, re.M)  # not root


def _command_lines() -> list[tuple[str, list[str]]]:
    lines = []
    for name, spec in _hiermap_services().items():
        lines.append((name, [_default(a) for a in spec["command"]]))
        health = spec.get("healthcheck") or {}
        if not health.get("disable"):
            test = health["test"]
            assert test[:2] == ["CMD", "hiermap"], name
            lines.append((f"{name} healthcheck", test[2:]))
    return lines


@pytest.mark.parametrize(("where", "argv"), _command_lines(), ids=[w for w, _ in _command_lines()])
def test_every_command_is_a_real_cli_line(where: str, argv: list[str]) -> None:
    """The whole line with --help appended: click rejects an unknown command or option before help."""
    from typer.testing import CliRunner

    from services.cli import app

    result = CliRunner().invoke(app, [*argv, "--help"])
    assert result.exit_code == 0, f"{where}: hiermap {' '.join(argv)}: {result.output}"
    assert "Usage:" in result.output


def _options(argv: list[str]) -> dict[str, str]:
    assert len(argv) % 2 == 0 and all(a.startswith("--") for a in argv[::2]), argv
    return {k[2:].replace("-", "_"): v for k, v in zip(argv[::2], argv[1::2], strict=True)}


@pytest.mark.parametrize("name", [n for n, s in _hiermap_services().items() if s["command"][0] == "service"])
def test_service_lines_are_valid_settings_of_that_stage(name: str) -> None:
    """`service <stage> --opt value ...` and HIERMAP_* env: fields of that stage's settings, valid values."""
    from services.catalog import SERVICES as CATALOG
    from services.catalog import resolve
    from services.settings import load_settings

    spec = SERVICES[name]
    command = [_default(a) for a in spec["command"]]
    settings_cls, _ = resolve(command[1])
    options = _options(command[2:])
    from services.lcai import IDLE_ENV  # lcai's own variable, read by the stage (not a settings field)

    env = {k[len("HIERMAP_") :].lower(): v for k, v in _env(spec).items()
           if k.startswith("HIERMAP_") and k != IDLE_ENV}
    assert set(options) | set(env) <= set(settings_cls.model_fields), name
    settings = load_settings(settings_cls, **{**env, **options})
    assert settings.vehicle == options["vehicle"] and name.startswith(settings.vehicle)
    for waited in filter(None, getattr(settings, "wait_for", "").split(",")):
        assert waited in CATALOG, (name, waited)


def _settings_fields() -> set[str]:
    import services
    from services.settings import ServiceSettings

    for mod in pkgutil.iter_modules(services.__path__, "services."):
        importlib.import_module(mod.name)
    fields: set[str] = set()
    stack = [ServiceSettings]
    while stack:
        cls = stack.pop()
        fields |= set(cls.model_fields)
        stack.extend(cls.__subclasses__())
    return fields


def test_environment_variables_are_settings_the_services_read() -> None:
    from services.lcai import IDLE_ENV  # a stage's own variable (not a settings field)

    fields = _settings_fields() | {IDLE_ENV[len("HIERMAP_") :].lower()}
    for name, spec in _hiermap_services().items():
        env = _env(spec)
        assert env["ZENOH_CONFIG"].startswith("/etc/zenoh/"), name
        for key in env:
            if key.startswith("HIERMAP_"):
                assert key[len("HIERMAP_") :].lower() in fields, (name, key)
            else:
                assert key == "ZENOH_CONFIG", (name, key)


def _host_path(spec: dict, container_path: str) -> Path | None:
    for volume in spec.get("volumes") or []:
        source, target = volume.split(":")[:2]
        if source.startswith(".") and (container_path == target or container_path.startswith(target + "/")):
            return (DEPLOY / source / container_path[len(target) :].lstrip("/")).resolve()
    return None


def test_volumes_and_referenced_files_exist_in_the_repo() -> None:
    for name, spec in SERVICES.items():
        for volume in spec.get("volumes") or []:
            source = volume.split(":")[0]
            if source.startswith("."):
                assert (DEPLOY / source).is_dir(), (name, volume)
        for arg in [*(spec.get("command") or []), *_env(spec).values()]:
            value = _default(str(arg))
            if value.startswith(("/etc/zenoh/", "/recordings/")):
                host = _host_path(spec, value)
                assert host is not None and host.is_file(), (name, value)


def _load(path: Path) -> dict:
    return json.loads(str(zenoh.Config.from_file(str(path))))


@pytest.mark.parametrize(
    "path", sorted((DEPLOY / "zenoh").glob("**/*.json5")), ids=lambda p: str(p.relative_to(DEPLOY / "zenoh"))
)
def test_every_zenoh_config_parses(path: Path) -> None:
    conf = _load(path)
    assert conf["mode"] in ("router", "client")
    assert conf["transport"]["shared_memory"]["enabled"] is False  # as the local sessions (session.py)


def test_client_configs_match_their_services_and_the_users_file() -> None:
    for name, spec in _hiermap_services().items():
        path = _host_path(spec, _env(spec)["ZENOH_CONFIG"])
        conf = _load(path)
        user = conf["transport"]["auth"]["usrpwd"]
        assert conf["mode"] == "client" and conf["connect"]["endpoints"] == ["tcp/router:7447"], name
        assert conf["connect"]["timeout_ms"] == -1 and conf["scouting"]["multicast"]["enabled"] is False, name
        assert USERS[user["user"]] == user["password"], name
        command = spec["command"]
        if "--vehicle" in command:  # a service runs with its own vehicle's credentials
            assert user["user"] == command[command.index("--vehicle") + 1], name
        else:
            assert user["user"] == "operator", name
        if "HIERMAP_CONNECT" in _env(spec):
            assert _env(spec)["HIERMAP_CONNECT"] == conf["connect"]["endpoints"][0], name


def test_router_config_authenticates_everyone_and_every_user_has_a_policy() -> None:
    router = SERVICES["router"]
    conf = _load(_host_path(router, router["command"][1]))
    assert conf["mode"] == "router" and conf["listen"]["endpoints"] == ["tcp/0.0.0.0:7447"]
    assert conf["scouting"]["multicast"]["enabled"] is False
    users_file = conf["transport"]["auth"]["usrpwd"]["dictionary_file"]
    assert _host_path(router, users_file) == DEPLOY / "zenoh" / "users.txt"
    acl = conf["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"] for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert {u for s in subjects.values() for u in s["usernames"]} == set(USERS)
    covered = set()
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= rules and set(policy["subjects"]) <= set(subjects), policy["id"]
        covered |= set(policy["subjects"])
    assert covered == set(subjects)
    # no rule lets anyone write outside a per-vehicle prefix
    for rule in acl["rules"]:
        if rule["flows"] == ["ingress"] and set(rule["messages"]) & {
            "put",
            "delete",
            "reply",
            "liveliness_token",
        }:
            assert all(re.fullmatch(r"hiermap/(uav/)?[a-z]+\d+/\*\*", k) for k in rule["key_exprs"]), rule[
                "id"
            ]


def test_tls_override_keeps_identities_and_access_control() -> None:
    """deploy/docker-compose.tls.yml merged onto the base file (as `docker compose -f A -f B`): every
    participant on a TLS endpoint with its own certificate, the same users and the same ACL."""
    from services.compose import load_compose

    project = load_compose([DEPLOY / "docker-compose.yml", DEPLOY / "docker-compose.tls.yml"], env={})
    assert set(project.services) == set(SERVICES)
    router = project.services["router"]
    assert router.command == ["-c", "/etc/zenoh/tls/router.json5"]
    tls_router = _load(DEPLOY / "zenoh" / "tls" / "router.json5")
    plain_router = _load(DEPLOY / "zenoh" / "router.json5")
    assert tls_router["access_control"] == plain_router["access_control"]
    assert tls_router["transport"]["auth"] == plain_router["transport"]["auth"]
    assert tls_router["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    assert tls_router["transport"]["link"]["tls"]["enable_mtls"] is True
    for svc in project.services.values():
        targets = {m.target: m for m in svc.mounts}
        assert targets["/etc/hiermap/certs"].source == "./tls/out" and targets["/etc/hiermap/certs"].read_only
        if svc.is_router:
            continue
        conf = _load(DEPLOY / "zenoh" / "tls" / Path(svc.environment["ZENOH_CONFIG"]).name)
        assert svc.environment["ZENOH_CONFIG"].startswith("/etc/zenoh/tls/"), svc.name
        user = conf["transport"]["auth"]["usrpwd"]
        tls = conf["transport"]["link"]["tls"]
        assert conf["connect"]["endpoints"] == ["tls/router:7447"] and USERS[user["user"]] == user["password"]
        assert tls["connect_certificate"] == f"/etc/hiermap/certs/{user['user']}.pem", svc.name
        assert svc.name.split("-")[0] == user["user"], svc.name
        if "HIERMAP_CONNECT" in svc.environment:
            assert svc.environment["HIERMAP_CONNECT"] == "tls/router:7447"
        assert "/etc/zenoh" in targets and "/etc/hiermap/certs" in targets  # merged, not replaced

"""Compose-file reading, the local rewriting rules and the process supervisor of `hiermap compose-run`.

The supervisor tests run real OS processes (small `python -c` programs) and check order, health
gating, restarts, failures, deadlines and that every process is gone afterwards.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from hiermap.errors import ConfigError
from services.compose import LocalMapper, LocalProcess, load_compose, plan_local
from services.compose_run import Supervisor

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy" / "docker-compose.yml"


def _compose(tmp: Path, spec: dict, name: str = "docker-compose.yml") -> Path:
    path = tmp / name
    path.write_text(yaml.safe_dump(spec))
    return path


def test_deployed_file_parses_with_anchors_and_interpolation(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UGV1_RECORDING", "/recordings/other.mcap")
    monkeypatch.delenv("UGV2_RECORDING", raising=False)
    project = load_compose(DEPLOY)
    ingest = project.services["ugv1-ingest"]
    replay = ingest.command[ingest.command.index("--replay") + 1]
    assert replay == "/recordings/other.mcap"  # ${VAR:-default} with VAR set
    ugv2 = project.services["ugv2-ingest"].command
    assert ugv2[ugv2.index("--replay") + 1] == "/recordings/fleet.mcap"  # ... and unset
    lcai = project.services["ugv2-lcai"].environment  # a merge key (<<: *ugv2) plus its own variable
    assert lcai["ZENOH_CONFIG"] == "/etc/zenoh/ugv2.json5" and lcai["HIERMAP_LCAI_IDLE_S"] == "2"
    assert ingest.environment["ZENOH_CONFIG"] == "/etc/zenoh/ugv1.json5"
    assert ingest.depends_on["ugv1-bayes"] == "service_healthy"  # override of the merged default
    assert project.services["ugv1-bayes"].depends_on == {"router": "service_started"}  # from the anchor
    assert project.services["router"].is_router
    assert project.services["operator"].profiles == ["tools"]
    assert project.extensions["x-hiermap"]["observer"] == "operator"


def test_plan_maps_router_endpoints_paths_and_configs(tmp_path: Path) -> None:
    project = load_compose(DEPLOY)
    plans, mapper = plan_local(project, tmp_path)
    by_name = {p.name: p for p in plans}
    assert "operator" not in by_name  # profile "tools" is not active
    order = [p.name for p in plans]
    assert order.index("router") < order.index("ugv1-bayes") < order.index("ugv1-ingest")
    router = by_name["router"]
    assert router.argv[:5] == [sys.executable, "-m", "services.cli", "router", "--config"]
    port = mapper.ports[("router", 7447)]
    assert router.argv[-2:] == ["--listen", f"tcp/127.0.0.1:{port}"]
    rconf = json.loads(Path(router.argv[5]).read_text())
    assert rconf["listen"]["endpoints"] == [f"tcp/127.0.0.1:{port}"]
    assert rconf["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(
        REPO / "deploy" / "zenoh" / "users.txt"
    )
    assert rconf["access_control"]["enabled"] is True  # everything else is kept
    bayes = by_name["ugv1-bayes"]
    assert bayes.argv[3:] == ["service", "bayes", "--vehicle", "ugv1"]
    cconf = json.loads(Path(bayes.env["ZENOH_CONFIG"]).read_text())
    assert cconf["connect"]["endpoints"] == [f"tcp/127.0.0.1:{port}"]
    assert cconf["transport"]["auth"]["usrpwd"]["user"] == "ugv1"
    assert bayes.env["HIERMAP_CONNECT"] == f"tcp/127.0.0.1:{port}"
    assert by_name["ugv1-recorder"].argv[-1] == str(tmp_path / "volumes" / "journals" / "ugv1.mcap")
    ingest = by_name["ugv1-ingest"].argv
    assert ingest[ingest.index("--replay") + 1].startswith(str(REPO / "recordings") + "/")
    assert bayes.healthcheck is not None and bayes.healthcheck[3:] == [
        "healthcheck",
        "--vehicle",
        "ugv1",
        "--service",
        "bayes",
    ]
    assert all(p.cwd == str(REPO) for p in plans)
    assert by_name["ugv1-recorder"].stop_grace_s == 30.0 and bayes.stop_grace_s == 10.0  # compose default


def test_override_files_merge_like_compose(tmp_path: Path) -> None:
    base = {
        "services": {
            "a": {
                "build": ".",
                "command": ["x", "1"],
                "environment": ["K=1", "L=2"],
                "volumes": ["./d:/d", "./e:/e"],
                "depends_on": {"b": {"condition": "service_started"}},
            },
            "b": {"build": "."},
        }
    }
    over = {"services": {"a": {"command": ["y"], "environment": {"L": "3", "M": "4"}, "volumes": ["./f:/e"]}}}
    project = load_compose([_compose(tmp_path, base), _compose(tmp_path, over, "override.yml")], env={})
    a = project.services["a"]
    assert a.command == ["y"]  # replaced
    assert a.environment == {"K": "1", "L": "3", "M": "4"}  # merged by variable
    assert [(m.source, m.target) for m in a.mounts] == [("./d", "/d"), ("./f", "/e")]  # merged by target
    assert a.depends_on == {"b": "service_started"} and "b" in project.services  # kept


def test_endpoint_and_path_rules(tmp_path: Path) -> None:
    spec = {
        "services": {
            "router": {"image": "eclipse/zenoh:1.10.2", "command": ["-c", "/etc/zenoh/r.json5"]},
            "a": {"build": ".", "volumes": ["./data:/data", "./data/sub:/data/sub:ro", "vol:/var/x"]},
        },
        "volumes": {"vol": None},
    }
    project = load_compose(_compose(tmp_path, spec))
    m = LocalMapper(project, tmp_path / "run")
    a = project.services["a"]
    client = m.endpoint("tcp/router:7447", "a")
    assert client == m.endpoint("tcp/0.0.0.0:7447", "router")  # the router's listen = its clients' connect
    assert m.endpoint("tls/router:7448#iface=eth0", "a").endswith("#iface=eth0")
    assert m.endpoint("tcp/10.1.2.3:7447", "a") == "tcp/10.1.2.3:7447"  # an external router stays
    assert m.endpoint("tcp/router:7447", "x") == client
    assert m.path("/data/sub/f.txt", a) == str(tmp_path / "data" / "sub" / "f.txt")  # longest mount wins
    assert m.path("/data/f.txt", a) == str(tmp_path / "data" / "f.txt")
    assert m.path("/var/x/j.mcap", a) == str(tmp_path / "run" / "volumes" / "vol" / "j.mcap")
    assert m.path("/dataset/f", a) == "/dataset/f"  # a prefix of a chunk is not a mount
    assert (tmp_path / "run" / "volumes" / "vol").is_dir()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"services": {}}, "non-empty top-level 'services:'"),
        ({"services": {"a": {"command": "x"}}}, "needs 'image:' or 'build:'"),
        ({"services": {"a": {"build": ".", "depends_on": ["b"]}}}, "unknown service 'b'"),
        (
            {
                "services": {
                    "a": {"build": ".", "depends_on": ["b"]},
                    "b": {"build": ".", "depends_on": ["a"]},
                }
            },
            "cycle",
        ),
        ({"services": {"a": {"build": ".", "volumes": ["data:/d"]}}}, "volume 'data' is not declared"),
        ({"services": {"a": {"build": ".", "environment": ["NOEQUALS"]}}}, "has no '='"),
        (
            {"services": {"r": {"image": "eclipse/zenoh:1.10.2", "command": ["zenohd"]}}},
            "must be ['-c', FILE]",
        ),
        ({"services": {"a": {"image": "redis:7"}}}, "cannot run it as a local process"),
        ({"services": {"a": {"build": ".", "stop_grace_period": "soon"}}}, "is not a duration like 10s"),
    ],
)
def test_bad_compose_files_raise_config_errors(tmp_path: Path, spec: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=None) as err:
        plan_local(load_compose(_compose(tmp_path, spec)), tmp_path / "run")
    assert message in str(err.value)


def test_missing_file_bad_yaml_and_missing_zenoh_config(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_compose(tmp_path / "nope.yml")
    bad = tmp_path / "bad.yml"
    bad.write_text("services: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_compose(bad)
    spec = {
        "services": {
            "a": {
                "build": ".",
                "environment": {"ZENOH_CONFIG": "/etc/zenoh/missing.json5"},
                "volumes": ["./z:/etc/zenoh"],
            }
        }
    }
    with pytest.raises(ConfigError, match="missing.json5.*does not exist"):
        plan_local(load_compose(_compose(tmp_path, spec)), tmp_path / "run")


# ------------------------------------------------------------------------------------ supervisor
def _proc(name: str, code: str, tmp: Path, **kw: object) -> LocalProcess:
    return LocalProcess(
        name=name,
        argv=[sys.executable, "-c", textwrap.dedent(code)],
        env=dict(os.environ),
        cwd=str(tmp),
        restart=str(kw.get("restart", "no")),
        depends_on=dict(kw.get("depends_on", {})),  # type: ignore[arg-type]
        healthcheck=kw.get("healthcheck"),  # type: ignore[arg-type]
    )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_health_gating_order_restart_and_completion(tmp_path: Path) -> None:
    server = _proc(
        "server",
        """
        import pathlib, signal
        pathlib.Path('ready').write_text('1')
        signal.pause()  # serve until the supervisor stops it
    """,
        tmp_path,
        restart="unless-stopped",
        healthcheck=[
            sys.executable,
            "-c",
            "import pathlib,sys; sys.exit(not pathlib.Path('ready').exists())",
        ],
    )
    flaky = _proc(
        "flaky",
        """
        import pathlib, sys
        assert pathlib.Path('ready').exists(), 'started before the server was healthy'
        n = pathlib.Path('count'); k = int(n.read_text()) if n.exists() else 0; n.write_text(str(k + 1))
        sys.exit(0 if k >= 1 else 3)
    """,
        tmp_path,
        restart="on-failure",
        depends_on={"server": "service_healthy"},
    )
    sup = Supervisor([server, flaky], tmp_path / "logs", timeout_s=30, exit_code_from="flaky")
    result = sup.run()
    assert result.ok, result.message
    assert result.restarts == {"server": 0, "flaky": 1}
    assert (tmp_path / "count").read_text() == "2"
    assert not _alive(sup.procs["server"].pid)  # stopped at the end


def test_failure_names_the_service_and_its_log(tmp_path: Path) -> None:
    long = _proc("long", "import signal; signal.pause()", tmp_path)  # runs until stopped
    bad = _proc("bad", "import sys; print('cannot open the recording'); sys.exit(4)", tmp_path)
    sup = Supervisor([long, bad], tmp_path / "logs", timeout_s=30, exit_code_from=None)
    result = sup.run(complete=lambda: False)
    assert not result.ok
    assert "'bad' exited with code 4" in result.message and "cannot open the recording" in result.message
    assert not _alive(sup.procs["long"].pid)


def test_restart_budget_and_deadline(tmp_path: Path) -> None:
    crash = _proc("crash", "import sys; sys.exit(1)", tmp_path, restart="always")
    result = Supervisor([crash], tmp_path / "logs", timeout_s=30, exit_code_from=None, max_restarts=2).run(
        complete=lambda: False
    )
    assert not result.ok and result.restarts["crash"] == 2 and "exited with code 1" in result.message
    stuck = _proc("stuck", "import signal; signal.pause()", tmp_path)  # never completes
    waiting = _proc("waiting", "pass", tmp_path, depends_on={"stuck": "service_completed_successfully"})
    sup = Supervisor([stuck, waiting], tmp_path / "logs2", timeout_s=1.5, exit_code_from="waiting")
    result = sup.run()
    assert (
        not result.ok
        and "did not complete within 1.5 s" in result.message
        and "['waiting']" in result.message
    )
    assert not _alive(sup.procs["stuck"].pid)


def test_cli_dry_run_and_failing_scenario(tmp_path: Path) -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "compose-run",
            str(DEPLOY),
            "--dry-run",
            "--run-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "ugv2-ingest: -m services.cli service ingest --vehicle ugv2" in out.stdout
    spec = {"services": {"job": {"build": ".", "command": ["compose-run", "/no/such.yml"], "restart": "no"}}}
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "compose-run",
            str(_compose(tmp_path, spec)),
            "--exit-code-from",
            "job",
            "--timeout",
            "60",
            "--run-dir",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=90,
    )
    assert out.returncode == 2
    assert "compose-run failed: service 'job' exited with code 2" in out.stderr
    assert "compose file '/no/such.yml' does not exist" in out.stderr  # the job's own log, quoted


def test_sigterm_to_compose_run_stops_every_child(tmp_path: Path) -> None:
    """compose-run itself terminated (SIGTERM, as `timeout` or a CI runner does): no child survives."""
    (tmp_path / "z").mkdir()
    (tmp_path / "z" / "r.json5").write_text('{mode: "router", listen: {endpoints: ["tcp/0.0.0.0:7447"]}}')
    spec = {
        "services": {
            "router": {
                "image": "eclipse/zenoh:1.10.2",
                "command": ["-c", "/z/r.json5"],
                "volumes": ["./z:/z"],
            }
        }
    }
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "compose-run",
            str(_compose(tmp_path, spec)),
            "--exit-code-from",
            "router",
            "--timeout",
            "120",
            "--run-dir",
            str(tmp_path / "run"),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    lines = []  # compose-run reports each child it started (a blocking read; it gives up at --timeout)
    while not any(line.startswith("compose-run: started router") for line in lines):
        line = proc.stdout.readline()
        assert line, f"compose-run ended before starting the router: {lines}"
        lines.append(line)
    proc.terminate()
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "interrupted" in err, out + err
    leftovers = [
        p for p in Path("/proc").iterdir() if p.name.isdigit() and _mentions(p, str(tmp_path / "run"))
    ]
    assert not leftovers


def _mentions(proc: Path, text: str) -> bool:
    try:
        return text in (proc / "cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return False

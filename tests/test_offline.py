"""`hiermap run` / `hiermap eval` / `hiermap ablate` on a short real recording (first Intel frames):
channels written, offline == in-memory pipeline, JSON structure, plots, and clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from schemas.recording import RecordingWriter, read_frames, read_metadata, recording_info

REPO = Path(__file__).resolve().parents[1]
INTEL = REPO / "recordings" / "intel.mcap"
N = 150


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=600)


@pytest.fixture(scope="module")
def short(tmp_path_factory) -> Path:  # noqa: ANN001
    path = tmp_path_factory.mktemp("rec") / "intel_short.mcap"
    frames = list(read_frames(INTEL))[:N]
    with RecordingWriter(path, metadata={"source": f"first {N} frames of recordings/intel.mcap"}) as rec:
        for f in frames:
            rec.write_frame(f)
    return path


@pytest.fixture(scope="module")
def run_out(short: Path) -> Path:
    out = short.with_name("intel_short_run.mcap")
    res = cli("run", str(short), "-o", str(out), "--scene-every", "50", "--set", "bayes.top_k=8")
    assert res.returncode == 0, res.stderr
    assert f"{N} frames" in res.stdout
    return out


def test_run_writes_every_output_channel(run_out: Path) -> None:
    ch = recording_info(run_out)["channels"]
    for key in ("frame", "label", "eigen/frame", "belief", "verify"):
        assert ch[f"hiermap/ugv1/{key}"]["count"] == N
    assert ch["hiermap/ugv1/verify"]["schema"] == "hiermap.Verification/1"
    assert ch["hiermap/ugv1/eigen/model"]["count"] >= 1
    assert ch["hiermap/ugv1/diag"]["count"] == 1
    assert ch["/ugv1/graph"]["schema"] == "foxglove.SceneUpdate"
    assert ch["/ugv1/graph"]["count"] == N // 50  # periodic, not per frame
    cfg = json.loads(read_metadata(run_out)["hiermap"]["config"])
    assert cfg["bayes"]["top_k"] == 8  # the --set override is the effective config


def test_offline_outputs_equal_in_memory_pipeline(short: Path, run_out: Path) -> None:
    # The in-memory side runs in a child with the CLI's BLAS threading (one thread, see
    # services.launcher.child_env): a different thread count may round the eigendecomposition differently.
    from services.launcher import child_env

    code = (
        "import json, sys\n"
        "from hiermap.pipeline import PipelineConfig\n"
        "from services.compare import diff_outputs, offline_messages, recorded_messages\n"
        "cfg = PipelineConfig.model_validate({'bayes': {'top_k': 8}})\n"
        "print(json.dumps(diff_outputs(offline_messages(sys.argv[1], pipeline_config=cfg), "
        "recorded_messages(sys.argv[2]))))\n"
    )
    res = subprocess.run([sys.executable, "-c", code, str(short), str(run_out)], capture_output=True,
                         text=True, cwd=REPO, env=child_env(), timeout=600)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout) == []


def test_eval_json_and_plots(run_out: Path, tmp_path: Path) -> None:
    js, plots = tmp_path / "res.json", tmp_path / "plots"
    res = cli("eval", str(run_out), "--json", str(js), "--plots", str(plots), "--radius", "3",
              "--radius", "5")
    assert res.returncode == 0, res.stderr
    doc = json.loads(js.read_text())
    assert set(doc) >= {"radius_3.0", "radius_5.0", "config", "protocol", "recording"}
    methods = {"hiermap", "hiermap_unverified", "scan_context", "histogram", "hist_icp", "eigen_nn",
               "seqslam"}
    assert set(doc["radius_3.0"]) == methods  # the run verified: hiermap (verified) + the filter alone
    for m in methods:
        s = doc["radius_3.0"][m]
        for k in ("recall_at_100p", "f1_max", "pr_auc", "n_revisits", "ms_per_frame"):
            assert k in s and k in s["frame_level"]
        assert 0.0 <= s["f1_max"] <= 1.0
        assert s["n_revisits"] == doc["radius_3.0"]["hiermap"]["n_revisits"] > 0
    assert doc["radius_5.0"]["hiermap"]["n_revisits"] >= doc["radius_3.0"]["hiermap"]["n_revisits"]
    assert doc["radius_3.0"]["hiermap"]["ms_per_frame"] > 0  # from the run's diag message
    for name in ("pr_curves.png", "trajectory_loops.png", "posterior.png"):
        p = plots / name
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_eval_of_an_input_recording_says_run_first(short: Path) -> None:
    res = cli("eval", str(short), "--no-peers")
    assert res.returncode == 2
    assert "hiermap run" in res.stderr and "Traceback" not in res.stderr


def test_bad_override_names_the_key(short: Path, tmp_path: Path) -> None:
    res = cli("run", str(short), "-o", str(tmp_path / "x.mcap"), "--set", "bayes.no_such_knob=3")
    assert res.returncode == 2 and "bayes.no_such_knob" in res.stderr
    res = cli("run", str(short), "-o", str(tmp_path / "x.mcap"), "--set", "eigenspace.n_components=-1")
    assert res.returncode == 2 and "n_components" in res.stderr


def test_ablate_smoke(short: Path, tmp_path: Path) -> None:
    js = tmp_path / "abl.json"
    res = cli("ablate", str(short), "--json", str(js), "--variant", "default", "--variant", "lambda=3",
              "--radius", "3", "--markdown")
    assert res.returncode == 0, res.stderr
    doc = json.loads(js.read_text())
    assert set(doc["variants"]) == {"default", "lambda=3"}
    assert doc["variants"]["lambda=3"]["overrides"] == {"eigenspace.n_components": 3}
    assert "radius_3.0" in doc["variants"]["default"]
    assert "| default |" in res.stdout


def test_every_default_ablation_variant_is_a_valid_override_that_changes_the_config() -> None:
    from hiermap.eval.ablation import DEFAULT_VARIANTS, override
    from hiermap.pipeline import PipelineConfig

    base = PipelineConfig()
    for name, updates in DEFAULT_VARIANTS.items():
        cfg = override(base, updates)  # raises ConfigError naming the key if a config field was renamed
        for key, value in updates.items():
            section, field = key.split(".")
            assert getattr(getattr(cfg, section), field) == value, (name, key)
        if updates and cfg == base:  # allowed only as one side of a pair (alignment=on / =off)
            others = [n for n, u in DEFAULT_VARIANTS.items() if n != name and set(u) == set(updates)]
            assert others, f"ablation variant {name!r} is the default config and has no counterpart"


def test_eval_table_from_result_files(tmp_path: Path) -> None:
    from services.cli.evaluation import results_markdown

    block = {"recall_at_100p": 0.5, "f1_max": 0.75, "pr_auc": 0.6, "n_revisits": 12, "ms_per_frame": 3.0,
             "frame_level": {"recall_at_100p": 0.25, "f1_max": 0.5, "pr_auc": 0.4}}
    doc = {"n_frames": 40, "radius_3.0": {"hiermap": block, "histogram": {**block, "f1_max": None}}}
    md = results_markdown({"toy": doc})
    assert "| toy | 40 | 12 | 0.50 / **0.75** / 0.60 (0.25 / 0.50 / 0.40) | 0.50 / **–** / 0.60" in md
    p = tmp_path / "toy.json"
    p.write_text(json.dumps(doc))
    res = cli("eval-table", str(p))
    assert res.returncode == 0 and "| toy | 40 |" in res.stdout
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    res = cli("eval-table", str(bad))
    assert res.returncode == 2 and "radius_" in res.stderr


def test_run_with_verify_disabled_writes_no_verify_channel(short: Path, tmp_path: Path) -> None:
    from services.offline import read_run

    out = tmp_path / "no_verify.mcap"
    res = cli("run", str(short), "-o", str(out), "--set", "verify.enabled=false")
    assert res.returncode == 0, res.stderr
    ch = recording_info(out)["channels"]
    assert "hiermap/ugv1/verify" not in ch and ch["hiermap/ugv1/belief"]["count"] == N
    run = read_run(out)
    assert list(run.verifications) == [] and np.isnan(run.verify_ms_per_frame)


def test_read_run_returns_the_recorded_verifications(run_out: Path) -> None:
    from services.offline import read_run

    run = read_run(run_out)
    vs = run.verifications
    assert [v.seq for v in vs] == [b.seq for b in run.beliefs]
    assert any(v.matched_seq >= 0 for v in vs)
    assert 0 < run.verify_ms_per_frame < run.ms_per_frame  # the verify share of the step time

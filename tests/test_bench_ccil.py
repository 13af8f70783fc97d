"""`ilkit bench ccil` end to end at the test size: tables, JSON, marked rows, reuse of finished runs."""

from __future__ import annotations

import json

import pytest


def test_bench_ccil_tiny(tmp_path):
    from ilkit.bench.ccil import ABLATIONS, SIZES, BenchRequest, run_bench

    out = tmp_path / "bench"
    req = BenchRequest(out, "tiny", env_config={"duration": 3})
    result = run_bench(req)
    md = (out / "ccil_tables.md").read_text()
    for block in ("roundabout", "intersection", "both"):
        for name in ("Expert (privileged)", "BC", "BC-perturb", "**CCIL**"):
            assert f"| {block} | {name} |" in md
    size = SIZES["tiny"]
    for row in ABLATIONS:
        line = next(line for line in md.splitlines() if line.startswith(f"| {row} |"))
        assert ("not run" in line) == (row not in size.ablations)
    for name in ("| BC |", "| BC-perturb |", "| CCIL |"):
        assert name in md.split("Table IV")[1]
    saved = json.loads((out / "ccil_results.json").read_text())
    assert len(saved["table1"]["both"]["ccil"]["collision"]) == size.train_seeds
    assert all(0.0 <= v <= 1.0 for v in saved["table1"]["both"]["bc"]["collision"])
    assert saved["table4"]["ccil"]["control"][0] > 0  # the LQR runs for CCIL
    # "w/o LQR" re-evaluates the main CCIL run with use_lqr off; a trained ablation has its own run folder
    assert result["runs"]["ablation:w/o LQR"] == result["runs"]["ccil"][:1]
    assert result["runs"]["ablation:std=0"][0] not in result["runs"]["ccil"]
    cfg = json.loads((out / "runs" / "ccil-sigma=0.0-seed1000" / "checkpoints" / "last" / "pretrained_model"
                      / "config.json").read_text())
    assert cfg["sigma"] == 0.0

    model = out / "runs" / "bc-seed1000" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    before = model.stat().st_mtime_ns
    run_bench(req)  # finished runs are reused, not retrained
    assert model.stat().st_mtime_ns == before

    with pytest.raises(ValueError, match="unknown size"):
        run_bench(BenchRequest(tmp_path / "x", "huge"))


def test_bench_cli(tmp_path, capsys):
    from ilkit.cli import main

    out = tmp_path / "toy"
    assert main(["bench", "ccil-toy", "--output", str(out), "--inits", "2", "--steps", "20"]) == 0
    assert (out / "fig6.png").is_file() and "CCIL" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main(["bench", "ccil-toy", "--output", str(tmp_path / "bad"), "--inits", "0"])
    assert e.value.code == 2
    for bad in (["--size", "huge"], ["--ablations", "w/o everything"], ["--workers", "0"]):
        with pytest.raises(SystemExit) as e:
            main(["bench", "ccil", "--output", str(tmp_path / "none"), *bad])
        assert e.value.code == 2
    assert not (tmp_path / "none").exists()

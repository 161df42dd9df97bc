"""The per-stage timing script: sums every benchmark file, and spans only the latest run for the elapsed line."""

import importlib.util
import os
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_workflow.py"


def _load():
    spec = importlib.util.spec_from_file_location("bench_workflow", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _benchmark(path: Path, wall: float, cpu: float, end: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"s\th:m:s\tmax_rss\tcpu_time\n{wall}\t0:00:00\t100.0\t{cpu}\n")
    os.utime(path, (end, end))


def test_stages_sum_all_files_and_elapsed_spans_the_latest_run(tmp_path, capsys):
    bench = _load()
    results = tmp_path / "results"
    old_end, start = 1_000_000.0, 2_000_000.0
    _benchmark(results / "benchmarks" / "train" / "stale.tsv", 50, 40, old_end)  # an earlier run's job
    _benchmark(results / "benchmarks" / "train" / "sft.tsv", 100, 90, start + 100)
    _benchmark(results / "benchmarks" / "eval" / "dirl-test.tsv", 30, 60, start + 160)
    stages = {e["stage"]: e for e in bench.per_stage(bench.read_benchmarks(results))}
    assert stages["train"]["jobs"] == 2 and stages["train"]["wall_s"] == 150 and stages["eval"]["cpu_s"] == 60
    assert bench.main([str(results), "--since", str(start)]) == 0
    out = capsys.readouterr().out
    assert "latest run (2 jobs" in out and "160.0 s" in out
    logs = tmp_path / "log"
    logs.mkdir()
    (logs / "2026-12-12T154241.564965.snakemake.log").write_text("")
    (logs / "2026-12-11T090000.000000.snakemake.log").write_text("")
    (logs / "notes.txt").write_text("")
    expected = __import__("datetime").datetime(2026, 12, 12, 15, 42, 41, 564965).timestamp()
    assert bench.latest_run_start(logs) == expected and bench.latest_run_start(tmp_path / "none") is None


def test_forked_jobs_get_their_cpu_and_memory_from_the_launcher_log(tmp_path, capsys):
    import json

    bench = _load()
    results = tmp_path / "results"
    start = 2_000_000.0
    _benchmark(results / "benchmarks" / "eval" / "a-test.tsv", 12.0, 0.1, start + 12)  # the forwarding client only
    _benchmark(results / "benchmarks" / "eval" / "b-test.tsv", 12.5, 0.1, start + 13)
    (results / "logs").mkdir(parents=True)
    records = [{"started": start + 0.2, "wall_s": 11.7, "cpu_s": 9.0, "max_rss_mib": 700.0},
               {"started": start + 0.6, "wall_s": 12.3, "cpu_s": 10.0, "max_rss_mib": 800.0}]
    (results / "logs" / "launcher.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records) + "torn")
    assert bench.main([str(results), "--since", str(start)]) == 0
    out = capsys.readouterr().out
    eval_line = next(line for line in out.splitlines() if line.startswith("eval"))
    assert eval_line.split()[1:] == ["2", "24.5", "19.2", "800"]
    assert "2 jobs ran forked from the warm launcher" in out


def test_longest_jobs_and_timeline_of_the_latest_run(tmp_path, capsys):
    from PIL import Image

    bench = _load()
    results = tmp_path / "results"
    start = 2_000_000.0
    _benchmark(results / "benchmarks" / "train" / "sft.tsv", 100, 90, start + 100)
    _benchmark(results / "benchmarks" / "eval" / "dirl-test.tsv", 30, 60, start + 160)
    _benchmark(results / "benchmarks" / "eval" / "base-test.tsv", 5, 5, start + 165)
    timeline = tmp_path / "timeline.png"
    assert bench.main([str(results), "--since", str(start), "--longest", "2", "--timeline", str(timeline)]) == 0
    out = capsys.readouterr().out
    listed = [line.split()[0] for line in out.splitlines() if line.startswith("  ")]
    assert listed == ["train/sft", "eval/dirl-test"]
    with Image.open(timeline) as image:
        assert image.format == "PNG" and image.size[0] > 1000

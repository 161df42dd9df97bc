"""A collection resumes only attempts made under the same setup; stale attempts are moved aside, never lost."""

from __future__ import annotations

import json

from spacetools.teachers.collect import ATTEMPTS, FINGERPRINT, _start_or_resume, run_fingerprint


def _attempts(out):
    folder = out / ATTEMPTS
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "trajectories.jsonl").write_text(json.dumps({"id": "a"}) + "\n")
    return folder


def test_same_setup_resumes_and_a_changed_prompt_starts_afresh(tmp_path):
    records = tmp_path / "records.parquet"
    records.write_bytes(b"x")
    first = run_fingerprint(teacher="scripted", system_prompt="Tools: point1.detect_one " * 4,
                            records_path=str(records))
    folder = _attempts(tmp_path)
    _start_or_resume(tmp_path, first)  # attempts without a fingerprint (an older run): moved aside
    assert not (folder / "trajectories.jsonl").exists()
    assert json.loads((folder / FINGERPRINT).read_text()) == first
    (folder / "trajectories.jsonl").write_text(json.dumps({"id": "b"}) + "\n")
    _start_or_resume(tmp_path, run_fingerprint(teacher="scripted", system_prompt="Tools: point1.detect_one " * 4,
                                               records_path=str(records)))
    assert (folder / "trajectories.jsonl").read_text().startswith('{"id": "b"}')  # same setup: resumed
    _start_or_resume(tmp_path, run_fingerprint(teacher="scripted", system_prompt="Tools: names only " * 4,
                                               records_path=str(records)))
    stale = sorted(tmp_path.glob(f"{ATTEMPTS}.stale-*"))
    assert len(stale) >= 1 and not (folder / "trajectories.jsonl").exists()
    kept = [json.loads(p.read_text()) for s in stale for p in s.glob("trajectories.jsonl")]
    assert {"id": "b"} in kept  # nothing is deleted


def test_a_regenerated_records_file_changes_the_fingerprint(tmp_path):
    records = tmp_path / "records.parquet"
    records.write_bytes(b"x")
    before = run_fingerprint(records_path=str(records))
    records.write_bytes(b"xy")
    assert run_fingerprint(records_path=str(records)) != before

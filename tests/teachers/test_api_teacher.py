"""The API universal teacher against recorded provider payloads (no live calls): Anthropic tool_use blocks and
OpenAI tool_calls drive a collection of three records through the real rollout loop and the real tools.

The provider sees the teacher's prompt (the extra instructions); the kept traces keep the student's system
prompt and never carry the teacher's instructions.
"""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest

try:  # anthropic >= 2.x ships on httpx2 and rejects httpx objects
    import httpx2 as anthropic_httpx
except ImportError:  # pragma: no cover - older SDKs use httpx
    anthropic_httpx = httpx

FIXTURES = Path(__file__).parent / "fixtures"


def _fill(value, fields):
    if isinstance(value, str):
        for key, text in fields.items():
            value = value.replace(f"<<{key}>>", text)
        return value
    if isinstance(value, list):
        return [_fill(v, fields) for v in value]
    if isinstance(value, dict):
        return {k: _fill(v, fields) for k, v in value.items()}
    return value


class RecordedProvider:
    """A MockTransport handler: per conversation, the recorded tool turn, then the recorded final turn.

    Conversations are told apart by their question; ``answers`` says what the recorded final turn answers
    for each question (the teacher is right on some, wrong on one). Requests are kept for inspection.
    """

    def __init__(self, fixture: str, answers: dict[str, str], module=httpx):
        self.recorded = json.loads((FIXTURES / fixture).read_text())
        self.answers, self.module, self.requests = answers, module, []

    @staticmethod
    def _question(request: dict) -> str:
        for message in request["messages"]:
            if message["role"] == "user":
                content = message["content"]
                return content if isinstance(content, str) else " ".join(
                    b.get("text", "") for b in content if b.get("type") == "text")
        raise AssertionError("no user message in the request")

    def __call__(self, request):
        from spacetools.teachers.scripted import parse_question, relation_phrase

        body = json.loads(request.content)
        self.requests.append(body)
        question = self._question(body)
        parsed = parse_question(question)
        answered = sum(m["role"] == "assistant" for m in body["messages"])
        payload = self.recorded["tool_turn" if answered == 0 else "final_turn"]
        fields = {"target": parsed.objects[0], "anchor": parsed.objects[1],
                  "relation": relation_phrase(parsed.relation), "answer": self.answers[question]}
        return self.module.Response(200, json=_fill(payload, fields))


@pytest.fixture(scope="module")
def three_records(split):
    """Two configuration questions the recording answers right (one yes, one no) and one it answers wrong."""
    from spacetools.benchmarks import read_records

    pool = [r for r in read_records(split) if r.qa_type == "robospatial_configuration"]
    yes = [r for r in pool if r.answer == "yes"]
    no = [r for r in pool if r.answer == "no"]
    assert len(yes) >= 2 and no
    chosen = [yes[0], no[0], yes[1]]
    answers = {yes[0].question: "yes", no[0].question: "no", yes[1].question: "no"}
    return chosen, answers


@pytest.mark.parametrize("provider", ["anthropic", "openai"])
def test_api_teacher_collects_on_recorded_payloads(provider, three_records, split, toolshed, profile, tmp_path):
    import dataclasses

    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.agent.rollout import RolloutConfig, RolloutEngine, RolloutTask
    from spacetools.teachers.api import TEACHER_INSTRUCTIONS, make_api_teacher
    from spacetools.teachers.collect import collect, export_teaching_set, mix, read_kept

    records, answers = three_records
    module = anthropic_httpx if provider == "anthropic" else httpx
    recorder = RecordedProvider(f"{provider}_teacher.json", answers, module)
    client = module.AsyncClient(transport=module.MockTransport(recorder))
    model = "claude-sonnet-4-5" if provider == "anthropic" else "gpt-5"
    teacher = make_api_teacher(provider, model, toolshed, api_key="sk-test", http_client=client,
                               cache_dir=str(tmp_path / "api_cache"))
    student = profile_system_prompt(profile, toolshed, "stage2_irl")
    root = str(Path(split).parent)
    config = dataclasses.replace(profile.traces, workers=3, max_attempts_factor=1.0)
    stats = collect(lambda writer: RolloutEngine(teacher, toolshed, RolloutConfig(max_turns=4), writer=writer),
                    lambda chunk: [RolloutTask.from_record(r, student, root=root) for r in chunk],
                    records, tmp_path / "universal", config, target=3, progress=False)

    # Three conversations of two requests each, every one with the teacher's prompt and native tool schemas.
    assert stats["attempts"] == 3 and stats["correct"] == 2 and len(recorder.requests) == 6
    for request in recorder.requests:
        system = request["system"] if provider == "anthropic" else request["messages"][0]["content"]
        assert system == teacher.teacher_system and TEACHER_INSTRUCTIONS in system and system != student
        names = {t["name"] if provider == "anthropic" else t["function"]["name"] for t in request["tools"]}
        assert "point1__detect_one" in names and "code_executor__exec" in names
    finals = [r for r in recorder.requests if any(m["role"] == "assistant" for m in r["messages"])]
    for request in finals:  # the tool results went back under the provider's own call ids
        ids = json.dumps(request["messages"])
        assert ("toolu_01Xk4r7Gm2QwPz9LcVb3Ny6T" if provider == "anthropic" else "call_Yw3Kd8Pq1Lm6Tz0Rb4Xn9Vc2") in ids

    kept = read_kept(tmp_path / "universal")
    assert sorted(t.id for t in kept) == sorted(r.id for r in records[:2])  # the wrong answer is not kept
    instruction_lines = [line for line in TEACHER_INSTRUCTIONS.splitlines() if len(line) > 20]
    for trajectory in kept:
        assert trajectory.system_prompt == student and trajectory.reward == 1.0
        assert [c.name for c in trajectory.turns[0].calls] == ["point1.detect_one", "point1.detect_one"]
        assert not any(c.error for c in trajectory.turns[0].calls)
        stored = json.dumps(trajectory.to_dict())
        assert not any(line in stored for line in instruction_lines)
    chosen, info = mix({"universal": kept}, profile.traces.mix_ratio, 0, 10)
    export_teaching_set(chosen, tmp_path / "teaching_set", info, {"universal": stats})
    exported = (tmp_path / "teaching_set" / "trl.jsonl").read_text()
    assert exported.count(json.dumps(student)[1:40]) == 2
    assert not any(json.dumps(line)[1:-1] in exported for line in instruction_lines)

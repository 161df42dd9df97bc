"""The API universal teacher: a frontier model (Anthropic, or any OpenAI-compatible endpoint) with every tool.

It runs on the same rollout loop and collection as the scripted teacher. As in the paper, the teacher's own
system prompt adds instructions on reading tool outputs and image coordinates; the stored traces keep the
student's system prompt (the one the task carries), so SFT trains on what the student sees at evaluation.
"""

from __future__ import annotations

from typing import Any

__all__ = ["TEACHER_INSTRUCTIONS", "APITeacher", "make_api_teacher"]

TEACHER_INSTRUCTIONS = """\
Notes for solving these tasks well:
- Read every tool output before the next step: it states what was found, the values you need and the names \
of the variables it stored. If a tool reports an error, read why, fix the call (or use another tool) and go on.
- Image coordinates are normalised: x from 0 (left edge) to 1 (right edge), y from 0 (top edge) to 1 (bottom \
edge). "Left of" in the image means a smaller x; "above" a smaller y; "closer to the camera" a smaller depth.
- Pass stored results to later calls by name ("$segmentation_mask", "$point_cloud", "$red_mug_detection") \
rather than copying numbers; use the code executor for comparisons and geometry over those variables.
- A pointer can be wrong: when a detection looks doubtful, check it with the other pointer or a segmentation.
- Keep turns short and give the final answer in exactly the format the question asks for."""


class APITeacher:
    """Wraps an API policy: its requests carry the teacher prompt (student prompt + instructions).

    ``teacher_system`` replaces the conversation's system message in what is sent; the conversation itself
    (and so the trajectory) keeps the student's.
    """

    concurrent = True

    def __init__(self, policy: Any, teacher_system: str, name: str | None = None):
        self.policy, self.teacher_system = policy, teacher_system
        self.name = name or f"universal:{getattr(policy, 'name', 'api')}"

    def _swap(self, conversation: list[dict]) -> list[dict]:
        rest = conversation[1:] if conversation and conversation[0].get("role") == "system" else conversation
        return [{"role": "system", "content": self.teacher_system}, *rest]

    async def generate(self, conversations: list[list[dict]], max_new_tokens: int | None = None) -> list[Any]:
        return await self.policy.generate([self._swap(c) for c in conversations], max_new_tokens)

    @property
    def stats(self) -> dict:
        return getattr(self.policy, "stats", {})


def make_api_teacher(provider: str, model: str, toolshed: Any = None, tools: list[str] | None = None,
                     base_url: str | None = None, cache_dir: str | None = None, **kwargs: Any) -> APITeacher:
    """An :class:`APITeacher` over ``make_api_policy`` (native tool schemas from the Toolshed; raises
    :class:`~spacetools.agent.api_models.APIModelNotConfigured` without a key or endpoint)."""
    from spacetools.agent.api_models import make_api_policy
    from spacetools.agent.prompts import build_system_prompt

    if base_url:
        kwargs["base_url"] = base_url
    policy = make_api_policy(provider, model, toolshed, tools=tools, cache_dir=cache_dir, **kwargs)
    system = build_system_prompt("tools", None, extra=TEACHER_INSTRUCTIONS)
    return APITeacher(policy, system)

"""The simulated robot study (the paper's Table 3): 20 manipulation tasks, a scripted teacher, a judge.

``tasks`` builds the seeded scenes, ``scripted`` is the perceive-then-act teacher (reusable for mock-robot
traces), ``runner`` drives any policy through the rollout loop with the `robot` tool, ``judge`` scores
from the physics and attributes failures, ``table`` writes the tables and strips, ``cli`` is
``spacetools robot``.
"""

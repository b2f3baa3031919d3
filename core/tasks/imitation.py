"""Imitation: no task reward; the prior alone shapes the motion (10 s episodes)."""
from __future__ import annotations

from core.tasks.base import Task
from core.tasks.registry import register


@register
class Imitation(Task):
    """reward = 0 (the SMP reward is added by the trainer); goal obs: none."""

    name = "imitation"
    episode_seconds = 10.0

    def __init__(self, episode_seconds: float = 10.0):
        super().__init__()
        from core.tasks.base import check_positive
        self.episode_seconds = check_positive("imitation.episode_seconds", episode_seconds)

    @classmethod
    def settings(cls):
        return ["episode_seconds"]

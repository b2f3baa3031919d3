"""Imitation: no task reward; the prior alone shapes the motion (10 s episodes).

Which bodies may touch the floor depends on the clip: a walk falls when anything but a foot
touches, a crawl moves on its shins, forearms and hands, a cartwheel puts its hands down. The
reference sets them per clip in its env files; here they are the task's ``contact_bodies``.
"""
from __future__ import annotations

from core.character.humanoid import BODY_NAMES, FOOT_BODIES
from core.errors import ConfigError
from core.tasks.base import Task, check_positive
from core.tasks.registry import register


@register
class Imitation(Task):
    """reward = 0 (the SMP reward is added by the trainer); goal obs: none.

    contact_bodies: the bodies allowed on the floor (default the feet); any other body touching it
    ends the episode as a fall. min_head_height: a fall also when the head goes below it (m; 0 turns
    the test off, as a crawl's or a roll's head comes near the floor).
    """

    name = "imitation"
    episode_seconds = 10.0

    def __init__(self, episode_seconds: float = 10.0, contact_bodies=FOOT_BODIES, min_head_height: float = 0.3):
        super().__init__()
        self.episode_seconds = check_positive("imitation.episode_seconds", episode_seconds)
        self.allowed_contact_bodies = _body_names("imitation.contact_bodies", contact_bodies)
        try:
            h = float("nan") if isinstance(min_head_height, bool) else float(min_head_height)
        except (TypeError, ValueError, OverflowError):
            h = float("nan")
        if not 0 <= h < float("inf"):
            raise ConfigError(f"imitation.min_head_height must be a height >= 0 in metres (0: no head test), "
                              f"got {min_head_height!r}")
        self.min_head_height = h if h > 0 else None

    @classmethod
    def settings(cls):
        return ["episode_seconds", "contact_bodies", "min_head_height"]

    def config(self) -> dict:
        return {"episode_seconds": self.episode_seconds, "contact_bodies": list(self.allowed_contact_bodies),
                "min_head_height": self.min_head_height or 0.0}


def _body_names(key: str, value) -> tuple[str, ...]:
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{key} must be a list of body names, got {value!r}; bodies: {', '.join(BODY_NAMES)}")
    if not value:
        raise ConfigError(f"{key} must name at least one body (with none, standing on the feet is a fall); "
                          f"bodies: {', '.join(BODY_NAMES)}")
    unknown = [v for v in value if v not in BODY_NAMES]
    if unknown:
        raise ConfigError(f"{key}: {', '.join(map(repr, unknown))} {'is' if len(unknown) == 1 else 'are'} not "
                          f"a body of the humanoid; bodies: {', '.join(BODY_NAMES)}")
    return tuple(value)

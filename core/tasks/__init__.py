"""Tasks for the humanoid env: goals, goal observations, rewards in [0, 1], terminations, markers."""
from core.tasks import carry, dodgeball, getup, imitation, locomotion  # noqa: F401  (registers tasks)
from core.tasks.base import ObjectReset, Task
from core.tasks.markers import Marker
from core.tasks.registry import make_task, register, task_class, task_names

__all__ = ["Task", "ObjectReset", "Marker", "make_task", "register", "task_class", "task_names"]

"""Which `env_kwargs` the pipeline refuses, wherever a run is started (CLI, API, form).

`env_kwargs` are the env's own constructor arguments. Those `gymnasium.make` reads for itself are
the pipeline's to choose: a `render_mode` of the user's would be used by the probe and the worker
(`human` opens a pygame window on the host: three at once crashed a server in libSDL2), and a
`max_episode_steps` clashes with the run's `max_steps`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from trainer.errors import EnvRefusedError

RESERVED_KWARGS = {
    "render_mode": "the pipeline picks its own (rgb_array for the frames it shows); a window or "
    "device mode such as human would open on the host",
    "max_episode_steps": "set the run's max_steps instead",
}
"""env_kwargs refused for every env, with why."""


def check_env_kwargs(env: str, env_kwargs: Mapping[str, Any]) -> None:
    """Refuses `env_kwargs` that set what the pipeline chooses itself (any value).

    Raises:
        EnvRefusedError: naming the refused key and why.
    """
    refused = sorted(RESERVED_KWARGS.keys() & env_kwargs.keys())
    if refused:
        key = refused[0]
        raise EnvRefusedError(
            f"env {env!r}: env_kwargs may not set {key!r}: {RESERVED_KWARGS[key]}"
        )

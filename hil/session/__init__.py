"""The session layer: one robot and one controller as processes on one bus, with the recorder,
scheduling and results that `hil run`, `hil soak`, `hil rt-check`, `hil identify` and `hil
compare` share. Commands call it; it never imports a command."""

from hil.session.config import (
    MODEL_ERROR_KEYS,
    RunConfig,
    check_sesc_file,
    check_wire_timing,
    node_configs,
    pitch_warning,
    validate,
    world_overrides,
)
from hil.session.nodes import controller_main, emulator_main
from hil.session.session import NodeResults, Session
from hil.session.timing import (
    MISS_LIMIT,
    MISS_TARGET,
    TARGETS,
    THIN_MARGIN,
    Target,
    tight_timing_warning,
)

__all__ = [
    "MISS_LIMIT",
    "MISS_TARGET",
    "TARGETS",
    "Target",
    "MODEL_ERROR_KEYS",
    "THIN_MARGIN",
    "NodeResults",
    "RunConfig",
    "Session",
    "check_sesc_file",
    "check_wire_timing",
    "controller_main",
    "emulator_main",
    "node_configs",
    "pitch_warning",
    "tight_timing_warning",
    "validate",
    "world_overrides",
]

"""Plumbing every layer uses: the config schema and loader, numbers and matrices from YAML, the
component registries' machinery, atomic file writes, and every error the package raises on
purpose (:mod:`.errors`)."""
from .config import load
from .errors import (
    BasisTraceError,
    CheckpointError,
    ClusterLost,
    ConfigError,
    Interrupted,
    ResumeError,
    RunFolderError,
    StateBlowUp,
    StepSizeUnderflow,
    UnsafeCheckpoint,
    UsageError,
    WriteError,
)

__all__ = ["BasisTraceError", "CheckpointError", "ClusterLost", "ConfigError", "Interrupted", "ResumeError",
           "RunFolderError", "StateBlowUp", "StepSizeUnderflow", "UnsafeCheckpoint", "UsageError", "WriteError", "load"]

"""Tracking controllers to compare the learned one against (the paper's Fig. 7)."""
from .base import TrackingController
from .classic import BacksteppingController, LQRController, PDController
from .learned import FrozenPolicyController
from .robust_nn_pd import RobustNNPDController

__all__ = ["TrackingController", "PDController", "LQRController", "BacksteppingController",
           "RobustNNPDController", "FrozenPolicyController"]

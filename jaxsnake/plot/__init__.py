"""Pictures and animations of rollouts and sweeps, with Matplotlib."""

from ._rollout import *  # noqa: F403
from ._rollout import PARAMETERS as PARAMETERS
from ._rollout import VARIABLES as VARIABLES
from ._rollout import __all__ as __all__

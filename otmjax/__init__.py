"""otmjax: differentiable explicit u-pw OTM solver for saturated soils (Navas et al. 2023)."""

__version__ = "0.1.0"

from . import analytic as analytic
from . import damping as damping
from . import scenes as scenes
from .adjoint import Bounded as Bounded
from .adjoint import Checkpointed as Checkpointed
from .adjoint import Plain as Plain
from .adjoint import make_step as make_step
from .calibrate import CalibrationResult as CalibrationResult
from .calibrate import calibrate as calibrate
from .integrators import Leapfrog as Leapfrog
from .integrators import PredictorCorrector as PredictorCorrector
from .params import Params as Params
from .saveat import SaveAt as SaveAt
from .scene import Scene as Scene
from .simulate import Result as Result
from .simulate import SimulationDiverged as SimulationDiverged
from .simulate import simulate as simulate
from .stabilization import Stabilization as Stabilization
from .state import State as State
from .step import reaction_force as reaction_force
from .sweep import SweepResult as SweepResult
from .sweep import batch_params as batch_params
from .sweep import sensitivities as sensitivities
from .sweep import sweep as sweep
from .timestep import critical_time_step as critical_time_step
from .timestep import diffusion_time_step as diffusion_time_step

"""The course simulator: writes genuine ROS logs of the LAD generalisation experiment (issue 2).

Entry points: :func:`simulate_experiment` (the ``ladpipe simulate`` command), :func:`load_course` and
:meth:`Course.ray_cast` (ground-truth geometry), :func:`demonstrator_function` (the true ``f(u, x)`` a model
should
recover), :class:`Assistant` (the pluggable assistant interface) and :class:`SimConfig` (every constant).
"""

from ladpipe.sim.assistant import Assistant, Demonstrator, Observation, demonstrator_function
from ladpipe.sim.config import SimConfig
from ladpipe.sim.course import Course, course_names, load_course
from ladpipe.sim.engine import SessionSpec, Trace, run_session
from ladpipe.sim.experiment import plan_sessions, simulate_experiment
from ladpipe.sim.ros import GAZE_MSG, GAZE_TYPE, TOPICS, ros1_typestore, ros2_typestore

__all__ = [
    "GAZE_MSG",
    "GAZE_TYPE",
    "TOPICS",
    "Assistant",
    "Course",
    "Demonstrator",
    "Observation",
    "SessionSpec",
    "SimConfig",
    "Trace",
    "course_names",
    "demonstrator_function",
    "load_course",
    "plan_sessions",
    "ros1_typestore",
    "ros2_typestore",
    "run_session",
    "simulate_experiment",
]

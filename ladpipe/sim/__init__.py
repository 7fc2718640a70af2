"""The course simulator: writes genuine ROS logs of the LAD generalisation experiment.

Entry points: :func:`simulate_experiment` (the ``ladpipe simulate`` command), :func:`load_course` and
:meth:`Course.ray_cast` (ground-truth geometry), :func:`demonstrator_function` (the true ``f(u, x)`` a model
should
recover), :class:`Assistant` (the pluggable assistant interface), :class:`PolicyAssistant` (a learned policy
through ``ladpipe.runtime`` driving the test tracks), :func:`table2` (the paper's Table II from a simulated
``sessions.yaml``) and :class:`SimConfig` (every constant).
"""

from ladpipe.sim.assistant import Assistant, Demonstrator, Observation, demonstrator_function
from ladpipe.sim.config import SimConfig
from ladpipe.sim.course import Course, course_names, load_course
from ladpipe.sim.engine import SessionSpec, Trace, run_session
from ladpipe.sim.experiment import CONDITIONS, plan_sessions, simulate_experiment
from ladpipe.sim.policy import PolicyAssistant
from ladpipe.sim.ros import GAZE_MSG, GAZE_TYPE, POLICY_TOPIC, TOPICS, ros1_typestore, ros2_typestore
from ladpipe.sim.table2 import table2

__all__ = [
    "CONDITIONS",
    "GAZE_MSG",
    "GAZE_TYPE",
    "POLICY_TOPIC",
    "TOPICS",
    "Assistant",
    "Course",
    "Demonstrator",
    "Observation",
    "PolicyAssistant",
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
    "table2",
]

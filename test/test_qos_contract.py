"""The QoS of DESIGN §4 is defined in delfly_ssl_learner.qos for the learning graph and the
hardware bridge; delfly_sim_bridge sits below the learner in the package order (the learner
reads its bags), so it keeps its own definitions. They must not drift apart: a best-effort
publisher never reaches a reliable subscriber."""

from delfly_sim_bridge import qos as sim
from delfly_ssl_learner import qos as learner


def profile(qos) -> tuple:
    return (qos.reliability, qos.durability, qos.history, qos.depth)


def test_the_simulator_and_the_learner_use_the_same_profiles() -> None:
    assert profile(sim.SENSOR_QOS) == profile(learner.SENSOR_DATA)
    assert profile(sim.RELIABLE_QOS) == profile(learner.RELIABLE)
    assert profile(sim.STATUS_QOS) == profile(learner.STATUS)

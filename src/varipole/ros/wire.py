"""The DDS side of ROS 2: domain, topic names, QoS profiles and a small participant.

ROS 2 maps a topic ``/cmd_vel`` to the DDS topic ``rt/cmd_vel``, a domain
``ROS_DOMAIN_ID`` to the DDS domain of that id, and its QoS profiles to DDS
policies (:data:`PROFILES`). A reader whose reliability is best effort
matches reliable and best-effort writers alike, so the odometry reader takes
both (``sensor_data`` QoS is common for odometry).

:data:`LOOPBACK_CONFIG` is a Cyclone DDS configuration that keeps every packet
on the loopback interface (unicast discovery to 127.0.0.1, no multicast):
the tests run on it with a random domain, and it is the way to try the nodes
on one machine without reaching a network.
"""

from __future__ import annotations

import os
import re
from typing import Any

from .._errors import MissingDependency, ScenarioError, SimulationError
from .._numbers import whole

try:
    from cyclonedds.core import DDSException, InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
except ImportError:  # pragma: no cover - exercised without the extra
    raise MissingDependency("varipole.ros", "cyclonedds", "ros") from None

__all__ = ["LOOPBACK_CONFIG", "MAX_DOMAIN", "PROFILES", "domain_id", "dds_topic", "qos", "Participant"]

#: Largest domain id of the standard port mapping (7400 + 250 * id stays below 65536).
MAX_DOMAIN = 232

#: A Cyclone DDS configuration (the text of ``CYCLONEDDS_URI``) that keeps every packet on ``lo``.
LOOPBACK_CONFIG = (
    '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
    "</Discovery></Domain></CycloneDDS>"
)

#: ROS 2's QoS profiles as ``(reliable, transient_local, depth)``; ``odometry`` is the reader that
#: takes reliable and best-effort writers alike.
PROFILES: dict[str, tuple[bool, bool, int]] = {
    "default": (True, False, 10),  # rclcpp's default: reliable, volatile, keep last 10
    "sensor_data": (False, False, 5),
    "latched": (True, True, 1),  # transient local: a late subscriber still gets the last message
    "odometry": (False, False, 10),
}


def domain_id(value: Any = None, *, field: str = "--domain") -> int:
    """The DDS domain: ``value`` if given, else ``ROS_DOMAIN_ID``, else 0 (ROS 2's rule).

    Raises
    ------
    ScenarioError
        Not a whole number in ``[0, MAX_DOMAIN]``, naming ``field`` or ``ROS_DOMAIN_ID``.
    """
    if value is None:
        text = os.environ.get("ROS_DOMAIN_ID", "").strip()
        if not text:
            return 0
        value, field = text, "ROS_DOMAIN_ID"
    if isinstance(value, str):
        try:
            value = int(value, 10)
        except ValueError:
            raise ScenarioError(field, f"must be a whole number from 0 to {MAX_DOMAIN}; got {value!r}.") from None
    number = whole(value, field, minimum=0)
    if number > MAX_DOMAIN:
        raise ScenarioError(field, f"must be a whole number from 0 to {MAX_DOMAIN}; got {number}.")
    return number


_NAME = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


def dds_topic(name: str, *, field: str = "topic") -> str:
    """The DDS topic of a ROS 2 topic: ``/cmd_vel`` -> ``rt/cmd_vel`` (a relative name is taken from ``/``)."""
    text = name if name.startswith("/") else "/" + name
    if not _NAME.match(text):
        raise ScenarioError(field, "must be a ROS 2 topic name: tokens of letters, digits and underscores "
                            f"separated by '/', not starting with a digit; got {name!r}.")  # fmt: skip
    return "rt" + text


def qos(profile: str) -> Qos:
    """The DDS QoS of one of :data:`PROFILES`."""
    reliable, latched, depth = PROFILES[profile]
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)) if reliable else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if latched else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
    )


class Participant:
    """One DDS participant with the writers and readers of a node and a wait set over its readers.

    Parameters
    ----------
    domain : int
        The DDS domain (see :func:`domain_id`).

    Raises
    ------
    SimulationError
        Cyclone DDS could not create the participant (e.g. ``CYCLONEDDS_URI``
        names an interface this machine does not have).
    """

    def __init__(self, domain: int) -> None:
        self.domain = domain
        try:
            self.dp = DomainParticipant(domain)
        except DDSException as exc:
            where = "the configuration in CYCLONEDDS_URI" if os.environ.get("CYCLONEDDS_URI") else "Cyclone DDS's defaults"
            raise SimulationError(f"could not join DDS domain {domain} with {where} (Cyclone DDS said why above): "
                                  f"{exc}") from None  # fmt: skip
        self.waitset = WaitSet(self.dp)
        self._topics: dict[str, Any] = {}

    def _topic(self, name: str, cls: type, field: str):
        key = dds_topic(name, field=field)
        if key not in self._topics:
            self._topics[key] = Topic(self.dp, key, cls)
        return self._topics[key]

    def writer(self, name: str, cls: type, profile: str = "default", *, field: str = "topic") -> DataWriter:
        """A writer of ROS 2 topic ``name`` (e.g. ``/cmd_vel``) with message class ``cls``."""
        return DataWriter(self.dp, self._topic(name, cls, field), qos(profile))

    def reader(self, name: str, cls: type, profile: str = "default", *, field: str = "topic") -> DataReader:
        """A reader of ROS 2 topic ``name``; new samples on it end :meth:`wait`."""
        reader = DataReader(self.dp, self._topic(name, cls, field), qos(profile))
        self.waitset.attach(ReadCondition(reader, ViewState.Any | InstanceState.Any | SampleState.NotRead))
        return reader

    def wait(self, seconds: float) -> None:
        """Block until a reader has new samples or ``seconds`` passed."""
        self.waitset.wait(duration(seconds=max(0.0, seconds)))


def matched(entity: Any) -> int:
    """How many remote readers (of a writer) or writers (of a reader) are matched now."""
    if isinstance(entity, DataWriter):
        return entity.get_publication_matched_status().current_count
    return entity.get_subscription_matched_status().current_count

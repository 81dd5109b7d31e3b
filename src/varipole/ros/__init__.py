"""varipole on the ROS 2 wire: a controller node, a simulated robot node and bags, without ROS.

ROS 2 nodes talk DDS. This sub-package is a DDS participant (Eclipse Cyclone
DDS's Python binding) that ROS 2 nodes exchange messages with: topic names
carry ROS 2's ``rt/`` prefix, type names are ROS 2's DDS names
(``geometry_msgs::msg::dds_::Twist_``), the payload is ROS 2's CDR and the QoS
are ROS 2's profiles. Nothing of ROS needs to be installed.

* :mod:`varipole.ros.messages`: the ROS 2 message types used, as Cyclone DDS
  IDL structs (their bytes are rosbags' CDR serialization);
* :mod:`varipole.ros.wire`: the domain, the QoS profiles, a loopback-only
  configuration and a small participant wrapper;
* :mod:`varipole.ros.control`: ``varipole ros control``, the controller node;
* :mod:`varipole.ros.sim`: ``varipole ros sim``, the simulated robot node;
* :mod:`varipole.ros.bag`: ``varipole bag``, a run as a ROS 2 bag;
* :mod:`varipole.ros.trajectory`: a bag as the desired trajectory
  (``[trajectory] type = "bag"``).

Needs the ``ros`` extra (``pip install 'varipole[ros]'``: cyclonedds,
rosbags); importing a module without it raises
:class:`~varipole.MissingDependency`.
"""

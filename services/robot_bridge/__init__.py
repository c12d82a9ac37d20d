"""robot_bridge: an arm's joint states and its wrist camera on the wire.

``handover robot_bridge --arm sim|kortex|ros2 --camera none|sim|kortex|realsense --robot ID
--connect ENDPOINT``

Publishes ``joint_states`` (40 Hz by default, any rate up to 1 kHz), ``camera/color``
(JPEG), ``camera/depth`` (16UC1 mm, registered to colour) and ``camera/info`` (1 Hz and on
change), each stamped at acquisition, and ``wrench`` from a ROS 2 arm's wrist F/T sensor.
It composes one arm source (``--arm``, :mod:`.arms`) with one camera source (``--camera``,
:mod:`.cameras`), each picked by name from its registry, so any camera can sit beside any
arm. The ``kortex`` arm reads a real Gen3's BaseCyclic feedback through Kinova's
``kortex_api`` (UDP 10001, 1 kHz); ``ros2`` any ROS 2 arm's JointState (and WrenchStamped)
over rmw_zenoh (:mod:`.ros2`, :mod:`.ft_sensor`); the ``kortex`` camera the Gen3's RTSP
colour and depth through GStreamer (:mod:`.gst`), depth registered to colour
(:mod:`.registration`); ``realsense`` a RealSense through pyrealsense2 (:mod:`.realsense`).
The ``sim`` sources read the simulated lab's (``handover world``). Every arm's feedback goes
through one mapping (:mod:`.feedback`). ``--backend NAME`` (deprecated) sets both.

Tested against the simulated lab's emulators (``handover emulate``) and the SDKs' software
devices; the Kortex session and its calibration calls are not (no kortex_api here:
docs/hardware.md).
"""

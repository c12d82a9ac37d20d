"""robot_bridge: the Kinova Gen3's joint states and wrist camera on the wire.

``handover robot_bridge --arm sim|kortex --camera sim|kortex --robot ID --connect ENDPOINT``

Publishes ``joint_states`` (40 Hz by default, any rate up to 1 kHz), ``camera/color``
(JPEG), ``camera/depth`` (16UC1 mm) and ``camera/info`` (1 Hz and on change), each stamped
at acquisition. It composes one arm source (``--arm``, :mod:`.arms`) with one camera
source (``--camera``, :mod:`.cameras`), each picked by name from its registry, so any
camera can sit beside any arm. The ``kortex`` arm reads a real Gen3's BaseCyclic feedback
through Kinova's ``kortex_api`` (UDP 10001, 1 kHz); the ``kortex`` camera its wrist
camera's RTSP colour and depth through OpenCV. The ``sim`` sources read the same feedback
and frames from the simulated lab (``handover world``). Every arm's feedback goes through
one mapping (:mod:`.feedback`). ``--backend NAME`` (deprecated) sets both.

Without an arm, the kortex path's feedback mapping is tested with recorded values; the
session set-up, the RTSP streams and the intrinsics call are not (see docs/sim.md).
"""

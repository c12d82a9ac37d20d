"""robot_bridge: the Kinova Gen3's joint states and wrist camera on the wire.

``handover robot_bridge --backend sim|kortex --robot ID --connect ENDPOINT``

Publishes ``joint_states`` (40 Hz by default, any rate up to 1 kHz), ``camera/color``
(JPEG), ``camera/depth`` (16UC1 mm) and ``camera/info`` (1 Hz and on change), each stamped
at acquisition. The ``kortex`` backend reads a real Gen3: BaseCyclic feedback through
Kinova's ``kortex_api`` (UDP 10001, 1 kHz) and the wrist camera's RTSP colour and depth
streams through OpenCV. The ``sim`` backend reads the same feedback and frames from the
simulated lab (``handover world``). Both go through one mapping (:mod:`.feedback`).

Without an arm, the kortex path's feedback mapping is tested with recorded values; the
session set-up, the RTSP streams and the intrinsics call are not (see the README).
"""

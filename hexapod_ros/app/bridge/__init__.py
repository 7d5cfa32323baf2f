"""The Galil bridge's logic without ROS: the re-check of every trajectory (:mod:`.gate`), the latched state
machine (:mod:`.state`), the worker that drives the contour streamer (:mod:`.worker`) and the bridge that holds
them and the controller links together (:mod:`.bridge`); :mod:`.executor` builds all of it from the node's parameters.
The ROS node ``nodes/galil_bridge.py`` is a thin shell."""
from hexapod_ros.app.bridge.bridge import GalilBridge
from hexapod_ros.app.bridge.gate import Checked, Gate, Refused, Request
from hexapod_ros.app.bridge.state import BridgeState, Latched, StopFlag

__all__ = ["GalilBridge", "Gate", "Request", "Checked", "Refused", "BridgeState", "Latched", "StopFlag"]

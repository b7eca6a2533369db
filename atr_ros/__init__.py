"""atr_ros: correlation-based automatic target recognition for swarmed UAVs (ROS 2 Jazzy).

Layers (data flows one way):
- ``atr_ros.core``: pure numpy (no ROS import): operators, statistics, camera geometry, target
  models, template bank, detection, fusion, evaluation.
- ``atr_ros.nodes``: thin ROS adapters: the detector and fusion nodes, message conversion, QoS.
- ``atr_ros.bag``, ``atr_ros.sim``, ``atr_ros.tools``, ``atr_ros.baselines``, ``atr_ros.cli``: tools.
"""
__version__ = "0.1.0"

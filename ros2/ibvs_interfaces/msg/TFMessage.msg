# Identical to tf2_msgs/msg/TFMessage (no tf2_msgs wheel on PyPI): the tests subscribe with it.
geometry_msgs/TransformStamped[] transforms

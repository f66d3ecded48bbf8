cmake_minimum_required(VERSION 3.8)
project(ibvs_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

# TFMessage: tf2_msgs/msg/TFMessage's definition, here because tf2_msgs has no PyPI wheel (the
# bridge publishes /tf with tf2_msgs' type name when tf2_msgs is installed; see docs/ros2.md).
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Point2.msg"
  "msg/TagDetection.msg"
  "msg/TagDetections.msg"
  "msg/FeatureValue.msg"
  "msg/TFMessage.msg"
  "msg/ServoRejection.msg"
  "action/Servo.action"
  DEPENDENCIES std_msgs geometry_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

# Why a Servo goal was rejected: a ROS 2 action's goal response carries no reason, so the bridge
# publishes it on /<robot>/servo/rejections (reliable, transient local) under the goal's UUID.
builtin_interfaces/Time stamp   # when the bridge rejected it (ROS clock)
uint8[16] goal_uuid             # the action goal's UUID (action_msgs GoalInfo.goal_id.uuid)
string reason                   # the bridge's or the controller's reason

# Why a Servo goal was rejected: a ROS 2 action's goal response carries no reason (and rclpy's goal
# callback sees no goal UUID), so the bridge publishes the reason on /<robot>/servo/rejections
# (reliable, transient local) with the goal's own fields for the client to match.
builtin_interfaces/Time stamp   # when the bridge rejected it (ROS clock)
int32 tag_id                    # the rejected goal's tag_id
string tag_family               # the rejected goal's tag_family
string features                 # the rejected goal's feature set
string reason                   # the bridge's or the controller's reason

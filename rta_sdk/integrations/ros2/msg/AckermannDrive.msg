# ackermann_msgs/msg/AckermannDrive (ros-drivers/ackermann_msgs), fields only: the type
# hash (RIHS01) depends on the fields, not on comments.
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk

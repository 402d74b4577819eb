# ackermann_msgs/msg/AckermannDriveStamped (ros-drivers/ackermann_msgs), fields only.
std_msgs/Header header
AckermannDrive drive

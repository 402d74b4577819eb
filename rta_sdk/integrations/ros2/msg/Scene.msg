# rta_msgs/msg/Scene: the scene features the rta-sdk arbiter decides on (docs/ros2.md).
#
# names and values are parallel: exactly the feature schema's names (any order, each once)
# with one value each, in the schema's units and range (`rta config default`, [schema]).
# The rta bridge rejects a message with a missing, unknown, repeated or out-of-range
# feature as a whole; the previous accepted scene stays in force until it is too old.

std_msgs/Header header
string[] names
float64[] values
int32 segment                 # route segment index; -1: not known
float64 segment_remaining_m   # [m] left on that segment; negative: not known

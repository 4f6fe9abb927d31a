"""ROS 2 over zenoh: the message codec (rosbags), the key expressions and attachments of
rmw_zenoh and zenoh-bridge-ros2dds, and the zenoh wiring of ROS topics."""

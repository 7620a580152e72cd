"""The wire: key expressions, versioned msgpack messages, zenoh sessions, the ROS 2 wire format, secure configs."""

"""Stand-in for the Universal Robots ROS 2 driver: limits, watchdog, forward position controller topic."""

"""Topic contract, QoS, status events, parameter schema and node/test helpers shared by every VLAS cell package."""

"""Robot descriptions (URDF, joint limits) of the UR5 and Franka Panda used by the sim, the detokenizer and the driver stub."""

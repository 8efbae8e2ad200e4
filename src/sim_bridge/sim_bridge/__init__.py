"""pybullet manipulation cell: UR5 or Panda, randomized tabletop scene, task library, scripted experts."""

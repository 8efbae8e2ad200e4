"""Audio capture with voice activity segmentation, espeak-ng synthesis and the shared speech frontend."""

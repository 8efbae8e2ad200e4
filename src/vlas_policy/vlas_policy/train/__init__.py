"""Training: stage 0 (LM warm-up), I (ASR), II (speech QA + ASR), III (robot), VLA baseline."""

"""The VLAS network and its processing: config, speech/vision encoders, tokenizer, checkpoints."""

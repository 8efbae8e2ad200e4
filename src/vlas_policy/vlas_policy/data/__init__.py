"""Generated training data: on-disk format, recording, corpora, the generator and the loader."""

# voice_rag_node parameters (voice_rag.voice_rag_node.VoiceRagParams documents each one).
voice_rag_node:
  ros__parameters:
    db_path: "~/.vlas/voice_profiles.db"   # SQLite profile store, created if missing
    model_path: ""                         # '' = the calibrated scoring model shipped in voice_rag
    threshold: .nan                        # NaN keeps the model's calibrated threshold
    torch_threads: 1

"""Voiceprint identification and the personal knowledge store (Voice RAG)."""

"""Rerun views of replays, live runs and logs (needs the ``viz`` extra: rerun-sdk). Import ``rerun_sink`` lazily."""

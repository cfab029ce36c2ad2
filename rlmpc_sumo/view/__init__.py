"""Views of an episode: the per-step trace, the top-down frame and the space-time diagram."""

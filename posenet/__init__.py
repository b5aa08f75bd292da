"""posenet package."""

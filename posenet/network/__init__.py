"""FFB6D-8OBB network blocks."""

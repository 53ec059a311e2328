"""End-to-end jobs that join the environments and the algorithms."""

"""Reference cases."""

"""The ``cloudvision`` command line."""

"""The live visualization node (``type = "viz"``, a listener); see README.md beside this file."""

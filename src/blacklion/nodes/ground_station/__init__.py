"""The headless ground station node: runs a mission procedure on the XTCE database (README.md)."""

"""The yamcs node: Yamcs mission control as a Black Lion ground node (see README.md)."""

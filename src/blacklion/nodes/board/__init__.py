"""The generic board node (``type = "board"``): any FSW executable on any register map."""

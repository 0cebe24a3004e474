"""cellctl vision: pure functions and small classes on numpy arrays (no I/O).

Image angle convention everywhere: x right, y down; a positive angle turns
+x toward +y (clockwise as seen on screen).
"""

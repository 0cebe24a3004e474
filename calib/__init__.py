"""cellctl calibration: geometry, image-to-robot mappings, hand-eye, calibration files."""

"""Overlays: detections, the reprojected reconstruction and its residuals drawn on video frames.

:mod:`.draw` holds the pure drawing (arrays in, pixels out); :mod:`.render`
streams a camera's frames from its video (or a grey canvas) through it into
an MP4 or PNG files.
"""

"""The markerless pipeline: cameras, calibration, 2D detection, triangulation,
the temporal shortest path, smoothing and exports.

Time is the first axis of every array; millimetres in memory (see
``sportspose.protocols``).
"""

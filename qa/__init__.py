"""The validation workbench: C3D markers, the joint-protocol fit (paper Eq. 2-6),
metrics (Eq. 7), Table 2, dataset statistics, the synthetic lab, reports and
the command line. Imports ``sportspose.protocols`` and ``sportspose.pipeline``.
"""

"""``sportspose batch``: every step of every session of a dataset, as tasks on Dask.

:mod:`.dataset` finds the sessions (a folder of session folders, or
``dataset.toml``), :mod:`.plan` lays out the tasks and their files,
:mod:`.manifest` records what each task read and wrote (the resumability),
:mod:`.tasks` runs one task on a worker with the commands' own functions,
:mod:`.runner` drives the graph on a ``distributed`` cluster, and
:mod:`.dataset_report` writes the table and report across subjects.
"""

"""Datasets in other projects' formats, read as (and written from) observations.

``lerobot``        LeRobot v3.0 datasets read as observations (pyarrow + PyAV, the ``lerobot`` extra)
``lerobot_write``  a LeRobot v3.0 dataset written from episodes (``roboart sim collect --format lerobot``)
``sources``        where a run's observation sets come from: a folder, or a dataset imported once
                   into a cache keyed by its content
"""

"""What the tests share, imported one way: ``from tests.helpers.<module> import ...``.

``paths`` (the repository and the third-party recordings), ``logs`` (ROS logs written with mcap's and rosbags'
writers), ``ingested`` (hand-built ingested sessions), ``simlog`` (the simulator's short config and reading its
logs back), ``pipeline`` (simulate -> ingest -> sync -> dataset in one call), ``datasets`` (tiny in-memory
Datasets), ``repro`` (a clean clone of the repository under `dvc repro`). Fixtures stay in the conftest files.
"""

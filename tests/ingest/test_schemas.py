"""schemas/raw/*.json describe exactly the tables ingest writes for the common types.

After a deliberate schema change, bump SCHEMA_VERSION and rewrite each file with ``expected(typ)``.
"""

from __future__ import annotations

import json

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ladpipe.ingest import SCHEMA_VERSION
from ladpipe.ingest.arrowtypes import schema_json
from ladpipe.ingest.decode import TopicDecoder
from tests.helpers.logs import GAZE, GAZE_TYPE
from tests.helpers.paths import REPO

SCHEMAS = REPO / "schemas" / "raw"
COMMON = [
    "sensor_msgs/msg/LaserScan",
    "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped",
    "std_msgs/msg/Bool",
    "tf2_msgs/msg/TFMessage",
    "nav_msgs/msg/Odometry",
    GAZE_TYPE,
]


def expected(typ: str) -> dict[str, object]:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(GAZE, GAZE_TYPE))
    return schema_json(TopicDecoder(ts, typ, cdr=True).schema, msgtype=typ, version=SCHEMA_VERSION)


@pytest.mark.parametrize("typ", COMMON)
def test_schema_file_matches_code(typ: str) -> None:
    path = SCHEMAS / (typ.replace("/", "__") + ".json")
    assert json.loads(path.read_text()) == expected(typ), f"{path.name} is out of date"

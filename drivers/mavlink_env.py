"""The one place that imports pymavlink.

pymavlink picks MAVLink 1 or 2 from the process environment when it is first
imported: without MAVLINK20=1, MAVLink 2 extension fields such as
HIGHRES_IMU.id are dropped (``m.id`` then returns the message id, 105). So this
module sets it before the import, and every other module imports pymavlink
through here.

`common` is the MAVLink 2 `common` dialect module: its message classes
(``common.mavlink_map[msgid]``) define the wire layouts the tlog reader decodes.
"""

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import DFReader, mavutil  # noqa: E402
from pymavlink.dialects.v20 import common  # noqa: E402

__all__ = ["DFReader", "common", "mavutil"]

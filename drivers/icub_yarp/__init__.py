"""iCub face through YARP: categories -> emotionInterface RPCs or one-string bottles to the face raw port.

The pure core (:mod:`.plan`) reuses the serial driver's category mapping and emotion table;
:mod:`.driver` is the YARP shell over :mod:`ferhal.yarp`; :mod:`.plugin` is the ``icub-yarp`` entry point.
"""

from .driver import DEFAULT_PORTS, IcubYarpDriver, open_icub_yarp
from .plan import PART_NAMES, Target, YarpFacePlan
from .plugin import IcubYarpPlugin

__all__ = ["DEFAULT_PORTS", "PART_NAMES", "IcubYarpDriver", "IcubYarpPlugin", "Target", "YarpFacePlan",
           "open_icub_yarp"]

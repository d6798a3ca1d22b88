"""ferhal-broker: a small MQTT 3.1.1 broker on asyncio (loopback by default).

In-process use (tests, demos): ``broker = Broker(BrokerConfig(port=0)); await broker.start()``,
then ``broker.addresses["mqtt"]`` is the bound (host, port); ``await broker.stop()`` ends it.
"""

from __future__ import annotations

from ferhal.broker.config import BrokerConfig, load_config
from ferhal.broker.server import Broker

__all__ = ["Broker", "BrokerConfig", "load_config"]

"""ferhal-broker: a small MQTT 3.1.1 broker on asyncio (loopback by default)."""

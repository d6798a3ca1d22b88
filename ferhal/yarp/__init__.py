"""A pure-Python YARP client: find the name server, connect to a port, send bottles (docs/YARP.md).

    conn = ferhal.yarp.connect("/icub/face/emotions/in")      # name server from yarp.conf
    conn.rpc(["set", "all", "hap"])                            # -> [Vocab('ok')]
    ferhal.yarp.connect("/icub/face/raw/in").write(["L02"])    # streaming, no reply

No YARP library is needed; only the ``tcp`` carrier and binary bottles are spoken.
"""

from .bottle import BottleError, Item, Vocab, decode, encode, read_bottle, to_text
from .carrier import CarrierError
from .conf import NameServer, conf_path, config_home, find_server, namespace, parse_server
from .names import Contact, NameServerError, check_port_name, query, register, unregister
from .port import Connection, NoReply, YarpError, connect

__all__ = [
    "BottleError", "CarrierError", "Connection", "Contact", "Item", "NameServer", "NameServerError", "NoReply",
    "Vocab", "YarpError", "check_port_name", "conf_path", "config_home", "connect", "decode", "encode",
    "find_server", "namespace", "parse_server", "query", "read_bottle", "register", "to_text", "unregister",
]

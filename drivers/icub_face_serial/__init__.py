"""iCub face-board driver: Expression -> 3-byte ASCII commands on a 9600 7E1 serial line."""

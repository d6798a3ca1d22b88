"""Pepper LED driver: Expression -> ALLeds calls over NAOqi (qi)."""

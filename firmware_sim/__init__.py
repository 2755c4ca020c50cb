"""The emulated Oloni unit: firmware (C, through ctypes), sensor physics, a BLE controller.

`FIRST_SERIAL` is here, importable without loading anything else: the serial of the first
emulated unit (`Oloni-0A11`; a tray's others follow it), which the studio's link expects too.
"""

#: The serial of the first emulated unit (a tray's others follow it).
FIRST_SERIAL = 0x0A11

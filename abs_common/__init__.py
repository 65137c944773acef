"""What the ECU and the plant both need: parameters, frame types, errors, the
DBC codec, bus opening and the fixed-rate loop.

``ecu`` and ``plant_sim`` never import each other; they meet here and on the bus.
"""

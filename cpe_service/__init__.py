"""CPE: circumferential positioning of pipe-inspection probes.

Importing this package is cheap: heavy dependencies (scipy, filterpy, zenoh)
are imported only by the modules that need them.
"""

__version__ = "0.1.0"

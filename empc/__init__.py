"""empc: explicit-MPC code generator for embedded C.

The pipeline turns a hybrid plant description (modes, guards, resets) and an MPC
specification per mode into embedded C, and proves the C against a Python plant.
"""

__version__ = "0.1.0"

"""globallocal: offline weld-path teaching with the Global-Local method."""

__version__ = "0.1.0"

"""cybercarpet: motion control for CyberCarpet-type omnidirectional locomotion platforms."""

__version__ = "0.1.0"

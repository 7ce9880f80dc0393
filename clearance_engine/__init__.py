"""clearance-engine: overhead power line corridor clearance engine.

The core (this package) imports no torch and no cv2; perception backends are
plugins (``clearance_engine.plugins``) registered through pluggy.
"""
__version__ = "0.1.0"

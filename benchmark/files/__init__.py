"""Files: atomic writes (``atomic``) and image decoding / encoding (``images``), one rule each for the suite."""

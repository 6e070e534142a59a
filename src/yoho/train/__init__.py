"""Training of the YOHO networks (needs the ``train`` extra: torch, pillow)."""

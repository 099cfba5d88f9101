"""``python -m regpn ...`` is the ``regpn`` command line (also under ``torchrun -m regpn train ...``)."""
from .cli import main

main()

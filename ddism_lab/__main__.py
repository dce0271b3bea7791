"""``python -m ddism_lab`` is the same as ``ddism-lab``."""

from ddism_lab.cli import main

main()

"""Make the test helpers beside this file importable (pytest runs with importlib mode)."""

from pathlib import Path
import sys

sys.path.insert(0, str(Path(__file__).parent))

"""Make the test helpers beside this file importable (pytest runs with importlib mode).

Appended, not prepended, as in the other packages' tests: tests/ puts its own folder first.
"""

from pathlib import Path
import sys

sys.path.append(str(Path(__file__).parent))

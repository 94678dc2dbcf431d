"""Make the test helpers beside this file importable (pytest runs with importlib mode).

Appended, not prepended: tests/ puts its own folder first, and its modules import names
from its conftest (`from conftest import DOMAIN_ID`), which a folder ahead of it would hide.
"""

from pathlib import Path
import sys

sys.path.append(str(Path(__file__).parent))

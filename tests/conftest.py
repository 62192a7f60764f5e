import sys
from pathlib import Path

# Test modules share helpers (e.g. irregular_layout) by importing each other.
sys.path.insert(0, str(Path(__file__).parent))

"""The paper's figure(s) 'fig4-6' (see mlvjax.app.figures): python experiments/fig4_6_separatrix_and_paths.py [OUT]."""

import sys
from pathlib import Path

from mlvjax.app.figures import FIGURES

if __name__ == "__main__":
    for path in FIGURES["fig4-6"](Path(sys.argv[1] if len(sys.argv) > 1 else "out/figures")):
        print(path)

"""The paper's figure(s) 'fig2-4' (see mlvjax.app.figures): python experiments/fig2_4_separatrix_and_paths.py [OUT]."""

import sys
from pathlib import Path

from mlvjax.app.figures import FIGURES

if __name__ == "__main__":
    for path in FIGURES["fig2-4"](Path(sys.argv[1] if len(sys.argv) > 1 else "out/figures")):
        print(path)

"""The paper's figure(s) 'fig3' (see mlvjax.app.figures): python experiments/fig3_phase_portrait.py [OUT]."""

import sys
from pathlib import Path

from mlvjax.app.figures import FIGURES

if __name__ == "__main__":
    for path in FIGURES["fig3"](Path(sys.argv[1] if len(sys.argv) > 1 else "out/figures")):
        print(path)

"""Entry script for a real Blender: ``blender -b --factory-startup -P blender_entry.py -- generate --config ... --out ...``.

Blender 4.2+ and 5.0 bundle Python 3.11, so the project's virtual environment (``.venv``, made by
``make setup``) supplies the pure-Python dependencies; ``BINSYNTH_SITE_PACKAGES`` can name another.
"""

import glob
import os
import sys

_repo = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, _repo)
_extra = os.environ.get("BINSYNTH_SITE_PACKAGES")
for _site in ([_extra] if _extra else glob.glob(os.path.join(_repo, ".venv", "lib", "python3.*", "site-packages"))):
    if os.path.isdir(_site) and _site not in sys.path:
        sys.path.append(_site)  # after Blender's own modules, so its bundled bpy and numpy win

from generator.cli import main  # noqa: E402

sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []))

"""One typed schema for every file a user writes, and the one decoder that checks it.

| file | schema | loaded by |
|---|---|---|
| run config (``roboart run CONFIG``) | :mod:`.run` ``RunFile`` | ``core/config.py`` ``RunConfig.load`` |
| factor library | :mod:`.library` ``LibraryFile`` | ``core/factors.py`` ``FactorLibrary.load`` |
| an edit program (a factor's ``ops``, a translator's or API's reply) | :mod:`.library` ``ProgramList`` | ``core/programs/base.py`` ``Program.from_json`` |
| program space (``roboart search --space``) | :mod:`.space` ``SpaceFile`` | ``core/search/space.py`` ``ProgramSpace.load`` |
| sim realisation file | :mod:`.sim` ``RealisationFile`` | ``sim/factors.py`` ``load_realisations`` |
| sim policy config (a checkpoint's ``config.json``) | :mod:`.sim` ``PolicyNet`` / ``Normalization`` | ``sim/policies/config.py`` |
| experiment config (``roboart experiment``'s settings) | :mod:`.experiment` ``Experiment`` | ``sim/experiment/config.py`` ``make_config`` |

Each schema declares fields, types and bounds (counts, sizes, string lengths, finite numbers in
range) and refuses unknown fields; :func:`decode` checks a file's values against it in one pass
and raises the loader's own error as one line naming the file and the field path. Checks that
relate fields to each other or to registries stay with the loader.
"""
from ._base import *  # noqa: F401,F403
from ._base import __all__  # noqa: F401

"""The run folder: :mod:`~objectfusion.run_folder.layout` names its files,
:mod:`~objectfusion.run_folder.write` writes them atomically, :mod:`~objectfusion.run_folder.read`
reads them back for ``view``, ``export`` and ``eval``."""

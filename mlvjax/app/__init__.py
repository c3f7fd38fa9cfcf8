"""The application layer, on top of the library: the ``mlvjax`` command line (``cli``), its
TOML configurations (``config``), the jobs that write result folders (``jobs``), the paper's
figures (``figures``) and the plotting they share (``plotting``). The library never imports
this package."""

"""The applications on top of the library: the ``pns`` command line, the demo and the plots."""

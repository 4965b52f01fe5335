"""Process exit codes, following sysexits(3) so that systemd and shells can tell failures apart."""

OK = 0
FAILURE = 1  # a flight or check that ran and failed (e.g. the demo did not land)
USAGE = 64  # EX_USAGE: bad command line
DATAERR = 65  # EX_DATAERR: bad input data (e.g. a corrupt flight log)
UNAVAILABLE = 69  # EX_UNAVAILABLE: the vehicle or the daemon could not be reached
SOFTWARE = 70  # EX_SOFTWARE: an internal error
CANTCREAT = 73  # EX_CANTCREAT: an output file or directory could not be created
CONFIG = 78  # EX_CONFIG: the configuration is invalid

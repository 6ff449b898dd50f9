"""`python -m samcli`: the same command line as `samcli`."""
from .main import main

main()

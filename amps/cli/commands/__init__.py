"""The commands of the `amps` command line, one module each (`amps.cli` dispatches to them).

A module adds its flags to the parser of its command (`add`) and runs it (`run`), importing what it
needs at its top: `amps.cli` imports only the module of the command that runs, so `amps experiment`
loads neither Zenoh nor MCAP, and `amps --help` none of them.
"""

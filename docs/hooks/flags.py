"""mkdocs hook: the flag reference page (flags.md), generated at build time from the command line's
own parsers (amps.cli.reference), so it is never written by hand and cannot drift from `--help`."""

from mkdocs.structure.files import File


def on_files(files, config):
    from amps.cli.reference import reference  # lazy: only when the site is built

    files.append(File.generated(config, "flags.md", content=reference()))
    return files

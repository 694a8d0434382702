"""The commands of `seajax.cli`, one module each (`tune`, `identify`, `sweep`); `common`
is shared."""

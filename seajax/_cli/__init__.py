"""The commands of `seajax.cli`, one module each (`tune`, `identify`); `common` is shared."""

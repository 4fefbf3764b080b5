//! The subcommands behind the CLI, one module each. They are the shell:
//! they read files, print and write, and call the core.

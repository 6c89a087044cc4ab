//! Configuration: camera presets and pipeline parameters, read from TOML under `config/`;
//! command-line flags override the file.

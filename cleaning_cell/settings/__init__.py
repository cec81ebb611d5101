"""The config layer: the parsers of config/*.yaml into core's and sim's values and dataclasses,
one module per core subpackage (geometry, kinematics, motion, paths, perception, setups, params)
and one for sim. Errors name file, field and value (ConfigError); core and sim never import
this package, cleaning_cell.config or cleaning_cell.configured (test_layers)."""

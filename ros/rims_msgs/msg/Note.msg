# A note the operator took during the run.
builtin_interfaces/Time stamp
string text

# logger=none: no logging
{}

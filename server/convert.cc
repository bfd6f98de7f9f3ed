// Placeholder until the conversions land (see convert.h).
#include "server/convert.h"

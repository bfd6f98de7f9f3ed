# Wire <-> core conversions (server/convert.h).
blindspot_add_test(convert_test SOURCES server/convert_test.cc LIBS blindspot_convert)

# Wire <-> core conversions (convert/convert.h).
blindspot_add_test(convert_test SOURCES convert/convert_test.cc LIBS blindspot_convert)

# Writes OUT, a C++ file holding the live map page's files (server/web/) as
# string constants, so that headwayd serves them without a folder beside it.
#   cmake -DSRC=server/web -DOUT=web_assets.cc -P embed_web.cmake
set(content "// Generated from server/web/ by cmake/embed_web.cmake; do not edit.\n")
string(APPEND content "#include \"server/web_api.h\"\n\nnamespace headway::server::web {\n")
foreach(pair "index.html;kIndexHtml" "app.js;kAppJs" "style.css;kStyleCss")
  list(GET pair 0 file)
  list(GET pair 1 name)
  file(READ "${SRC}/${file}" text)
  string(FIND "${text}" ")HWWEB\"" clash)
  if(NOT clash EQUAL -1)
    message(FATAL_ERROR "${file} contains the raw-string delimiter )HWWEB\"")
  endif()
  string(APPEND content "extern const char ${name}[] = R\"HWWEB(${text})HWWEB\";\n")
endforeach()
string(APPEND content "}  // namespace headway::server::web\n")
file(WRITE "${OUT}" "${content}")

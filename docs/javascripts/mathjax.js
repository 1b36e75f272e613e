// MathJax for the maths of the pages and docstrings (pymdownx.arithmatex in generic mode
// wraps it in \(...\) and \[...\] inside elements of class "arithmatex") and of the
// notebooks' Markdown cells (raw $...$ and $$...$$ inside "jp-RenderedMarkdown"); nothing
// else is searched. Re-typeset on every page of the instant navigation.
window.MathJax = {
  tex: {
    inlineMath: [["\\(", "\\)"], ["$", "$"]],
    displayMath: [["\\[", "\\]"], ["$$", "$$"]],
    processEscapes: true,
    processEnvironments: true,
  },
  options: {
    ignoreHtmlClass: ".*|",
    processHtmlClass: "arithmatex|jp-RenderedMarkdown",
  },
};

document$.subscribe(() => {
  MathJax.startup.output.clearCache();
  MathJax.typesetClear();
  MathJax.texReset();
  MathJax.typesetPromise();
});

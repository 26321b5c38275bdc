//! The one way hrapr writes an HTML page: a minijinja template that extends `base.html` (the
//! style sheet, the footer), rendered from a serialised context. Text is HTML-escaped unless a
//! template marks it `|safe` (inline SVG figures, markup the context builds on purpose).

use minijinja::value::Serde;
use minijinja::{AutoEscape, Environment, Output, State, Value};
use serde::Serialize;

/// The layout every page extends.
const BASE: &str = include_str!("../templates/base.html");

/// The one style sheet.
const STYLE: &str = include_str!("../templates/style.css");

/// Renders `source` (a template named `name` that extends `base.html`) with `context`.
///
/// ```
/// let html = hrapr_eval::page::render(
///     "hello.html",
///     r#"{% extends "base.html" %}{% block title %}hi{% endblock %}{% block body %}<p>{{ who }}</p>{% endblock %}"#,
///     serde_json::json!({"who": "<you>"}),
/// )
/// .unwrap();
/// assert!(html.contains("<p>&lt;you&gt;</p>"));
/// ```
pub fn render(name: &str, source: &str, context: impl Serialize) -> Result<String, PageError> {
    let mut env = Environment::new();
    env.set_auto_escape_callback(|_| AutoEscape::None);
    env.set_formatter(escape);
    env.add_global("style", Value::from_safe_string(STYLE.to_string()));
    env.add_global("version", env!("CARGO_PKG_VERSION"));
    env.add_template("base.html", BASE)?;
    env.add_template_owned(name.to_string(), source.to_string())?;
    let html = env.get_template(name)?.render(Serde(&context))?;
    Ok(html)
}

/// Writes a value into the page: safe strings as they are, everything else with `&`, `<`, `>`
/// and `"` escaped (minijinja's HTML escaping would turn `/` into `&#x2f;`, which the tables'
/// `t/r` cells are full of).
fn escape(out: &mut Output, _: &mut State, value: &Value) -> Result<(), minijinja::Error> {
    let text = value.to_string();
    let text = if value.is_safe() {
        text
    } else if value.is_none() || value.is_undefined() {
        String::new()
    } else {
        escaped(&text)
    };
    out.write_str(&text).map_err(minijinja::Error::from)
}

/// `s` with the characters HTML gives meaning to escaped.
pub fn escaped(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Why a page could not be rendered: a template error (a bug here, never the user's input).
#[derive(Debug, thiserror::Error)]
#[error("rendering an HTML page: {0:#}")]
pub struct PageError(#[from] minijinja::Error);

#[cfg(test)]
mod tests {
    use super::*;

    const PAGE: &str = r#"{% extends "base.html" %}{% block title %}t{% endblock %}{% block body %}{{ a }}|{{ b|safe }}|{{ n }}|{{ missing }}{% endblock %}"#;

    #[test]
    fn text_is_escaped_and_safe_markup_is_not() {
        let html = render(
            "t.html",
            PAGE,
            serde_json::json!({"a": "1/2 <b>&\"", "b": "<svg/>", "n": null}),
        )
        .unwrap();
        assert!(html.contains("1/2 &lt;b&gt;&amp;&quot;|<svg/>||"), "{html}");
        assert!(html.starts_with("<!doctype html>") && html.contains("<style>body{"));
        assert!(html.contains(env!("CARGO_PKG_VERSION")));
    }

    #[test]
    fn a_broken_template_is_an_error() {
        assert!(render("t.html", "{% extends \"base.html\" %}{% block", ()).is_err());
    }
}

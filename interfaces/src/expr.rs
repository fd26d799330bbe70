//! Numbers in configuration files: a plain TOML number, or a short arithmetic expression in a
//! string (`"pi/4"`, `"1 - sqrt(2)"`, `"4*pi/25"`), so that the paper's exact values can be
//! written as the paper writes them.

use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

/// A real number read from a configuration file.
#[derive(Debug, Clone, Copy, PartialEq, Default, JsonSchema)]
#[schemars(transparent)]
pub struct Num(pub f64);

impl Num {
    pub fn get(self) -> f64 {
        self.0
    }
}

impl From<f64> for Num {
    fn from(v: f64) -> Self {
        Num(v)
    }
}

impl Serialize for Num {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_f64(self.0)
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Num;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or an expression string such as \"pi/4\" or \"1 - sqrt(2)\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Num, E> {
                Ok(Num(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Num, E> {
                eval(v)
                    .map(Num)
                    .map_err(|e| E::custom(format!("cannot evaluate \"{v}\": {e}")))
            }
        }
        d.deserialize_any(V)
    }
}

/// Why an expression could not be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExprError {
    #[error("unexpected character `{0}` at offset {1}")]
    BadChar(char, usize),
    #[error("unexpected end of expression")]
    UnexpectedEnd,
    #[error("unexpected `{0}` at offset {1}")]
    Unexpected(String, usize),
    #[error("unknown name `{0}` (known: pi, sqrt(...))")]
    UnknownName(String),
    #[error("the result is not a finite number")]
    NotFinite,
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(f64),
    Ident(String),
    Op(char),
}

fn lex(s: &str) -> Result<Vec<(Tok, usize)>, ExprError> {
    let mut out = Vec::new();
    let b: Vec<char> = s.chars().collect();
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        if c.is_whitespace() {
            i += 1;
        } else if c.is_ascii_digit() || c == '.' {
            let start = i;
            while i < b.len()
                && (b[i].is_ascii_digit()
                    || b[i] == '.'
                    || b[i] == 'e'
                    || b[i] == 'E'
                    || ((b[i] == '-' || b[i] == '+') && (b[i - 1] == 'e' || b[i - 1] == 'E')))
            {
                i += 1;
            }
            let text: String = b[start..i].iter().collect();
            let v = text
                .parse::<f64>()
                .map_err(|_| ExprError::Unexpected(text.clone(), start))?;
            out.push((Tok::Num(v), start));
        } else if c.is_ascii_alphabetic() || c == '_' {
            let start = i;
            while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == '_') {
                i += 1;
            }
            out.push((Tok::Ident(b[start..i].iter().collect()), start));
        } else if "+-*/()".contains(c) {
            out.push((Tok::Op(c), i));
            i += 1;
        } else {
            return Err(ExprError::BadChar(c, i));
        }
    }
    Ok(out)
}

struct Parser {
    toks: Vec<(Tok, usize)>,
    pos: usize,
}

impl Parser {
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.pos).map(|t| &t.0)
    }
    fn next(&mut self) -> Result<(Tok, usize), ExprError> {
        let t = self
            .toks
            .get(self.pos)
            .cloned()
            .ok_or(ExprError::UnexpectedEnd)?;
        self.pos += 1;
        Ok(t)
    }
    fn expect(&mut self, c: char) -> Result<(), ExprError> {
        match self.next()? {
            (Tok::Op(o), _) if o == c => Ok(()),
            (t, at) => Err(ExprError::Unexpected(format!("{t:?}"), at)),
        }
    }
    // sum := term (('+'|'-') term)*
    fn sum(&mut self) -> Result<f64, ExprError> {
        let mut v = self.term()?;
        while let Some(Tok::Op(o @ ('+' | '-'))) = self.peek().cloned() {
            self.pos += 1;
            let r = self.term()?;
            v = if o == '+' { v + r } else { v - r };
        }
        Ok(v)
    }
    // term := unary (('*'|'/') unary)*
    fn term(&mut self) -> Result<f64, ExprError> {
        let mut v = self.unary()?;
        while let Some(Tok::Op(o @ ('*' | '/'))) = self.peek().cloned() {
            self.pos += 1;
            let r = self.unary()?;
            v = if o == '*' { v * r } else { v / r };
        }
        Ok(v)
    }
    fn unary(&mut self) -> Result<f64, ExprError> {
        match self.peek() {
            Some(Tok::Op('-')) => {
                self.pos += 1;
                Ok(-self.unary()?)
            }
            Some(Tok::Op('+')) => {
                self.pos += 1;
                self.unary()
            }
            _ => self.atom(),
        }
    }
    fn atom(&mut self) -> Result<f64, ExprError> {
        match self.next()? {
            (Tok::Num(v), _) => Ok(v),
            (Tok::Op('('), _) => {
                let v = self.sum()?;
                self.expect(')')?;
                Ok(v)
            }
            (Tok::Ident(name), _) => match name.as_str() {
                "pi" => Ok(std::f64::consts::PI),
                "sqrt" => {
                    self.expect('(')?;
                    let v = self.sum()?;
                    self.expect(')')?;
                    Ok(v.sqrt())
                }
                _ => Err(ExprError::UnknownName(name)),
            },
            (t, at) => Err(ExprError::Unexpected(format!("{t:?}"), at)),
        }
    }
}

/// Evaluates an arithmetic expression with `+ - * /`, parentheses, `pi` and `sqrt(...)`.
pub fn eval(s: &str) -> Result<f64, ExprError> {
    let mut p = Parser {
        toks: lex(s)?,
        pos: 0,
    };
    let v = p.sum()?;
    if let Some((t, at)) = p.toks.get(p.pos) {
        return Err(ExprError::Unexpected(format!("{t:?}"), *at));
    }
    if !v.is_finite() {
        return Err(ExprError::NotFinite);
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn evaluates_the_papers_values() {
        assert_eq!(eval("pi/4").unwrap(), PI / 4.0);
        assert_eq!(eval("1 - sqrt(2)").unwrap(), 1.0 - 2f64.sqrt());
        assert_eq!(eval("4*pi/25").unwrap(), 4.0 * PI / 25.0);
        assert_eq!(eval("-(1 + 2) * 3").unwrap(), -9.0);
        assert_eq!(eval("1e-3 + 2.5E+1").unwrap(), 25.001);
        assert_eq!(eval("5*pi/4").unwrap(), 5.0 * PI / 4.0);
    }

    #[test]
    fn rejects_garbage() {
        assert!(matches!(eval("pi/"), Err(ExprError::UnexpectedEnd)));
        assert!(matches!(eval("tau"), Err(ExprError::UnknownName(_))));
        assert!(matches!(eval("1 $ 2"), Err(ExprError::BadChar('$', 2))));
        assert!(matches!(eval("1/0"), Err(ExprError::NotFinite)));
        assert!(eval("(1").is_err());
        assert!(eval("1 2").is_err());
    }
}

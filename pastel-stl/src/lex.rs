//! The lexer: STL text to tokens, one at a time, no allocation.

use crate::error::{ParseError, ParseErrorKind};

/// A reserved word of the dialect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Keyword {
    Always,
    Eventually,
    Until,
    Let,
    True,
    False,
    And,
    Or,
    Not,
    Implies,
    Inf,
}

impl Keyword {
    fn from_word(word: &str) -> Option<Keyword> {
        Some(match word {
            "G" | "always" | "globally" => Keyword::Always,
            "F" | "eventually" | "finally" => Keyword::Eventually,
            "U" | "until" => Keyword::Until,
            "let" => Keyword::Let,
            "true" => Keyword::True,
            "false" => Keyword::False,
            "and" => Keyword::And,
            "or" => Keyword::Or,
            "not" => Keyword::Not,
            "implies" => Keyword::Implies,
            "inf" => Keyword::Inf,
            _ => return None,
        })
    }
}

/// A token; names and numbers borrow the source text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Token<'s> {
    Ident(&'s str),
    Number(&'s str),
    Keyword(Keyword),
    LParen,
    RParen,
    LBracket,
    RBracket,
    Comma,
    Semicolon,
    Equals,
    Star,
    Plus,
    Minus,
    Less,
    LessEqual,
    Greater,
    GreaterEqual,
    /// `!`
    Not,
    /// `&` or `&&`
    And,
    /// `|` or `||`
    Or,
    /// `->`
    Arrow,
    Eof,
}

/// A token and the byte range it covers.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Spanned<'s> {
    pub(crate) token: Token<'s>,
    pub(crate) start: usize,
    pub(crate) end: usize,
}

/// Reads the token that starts at or after `pos`, skipping whitespace and `#` comments.
pub(crate) fn next_token(src: &str, mut pos: usize) -> Result<Spanned<'_>, ParseError> {
    let bytes = src.as_bytes();
    loop {
        match bytes.get(pos) {
            Some(b) if b.is_ascii_whitespace() => pos += 1,
            Some(b'#') => {
                while let Some(&b) = bytes.get(pos) {
                    if b == b'\n' {
                        break;
                    }
                    pos += 1;
                }
            }
            _ => break,
        }
    }
    let start = pos;
    let Some(&first) = bytes.get(pos) else {
        return Ok(Spanned {
            token: Token::Eof,
            start,
            end: start,
        });
    };
    let two = |second: u8| bytes.get(pos + 1) == Some(&second);
    let (token, len) = match first {
        b'(' => (Token::LParen, 1),
        b')' => (Token::RParen, 1),
        b'[' => (Token::LBracket, 1),
        b']' => (Token::RBracket, 1),
        b',' => (Token::Comma, 1),
        b';' => (Token::Semicolon, 1),
        b'=' => (Token::Equals, 1),
        b'*' => (Token::Star, 1),
        b'+' => (Token::Plus, 1),
        b'-' if two(b'>') => (Token::Arrow, 2),
        b'-' => (Token::Minus, 1),
        b'<' if two(b'=') => (Token::LessEqual, 2),
        b'<' => (Token::Less, 1),
        b'>' if two(b'=') => (Token::GreaterEqual, 2),
        b'>' => (Token::Greater, 1),
        b'!' => (Token::Not, 1),
        b'&' if two(b'&') => (Token::And, 2),
        b'&' => (Token::And, 1),
        b'|' if two(b'|') => (Token::Or, 2),
        b'|' => (Token::Or, 1),
        b'0'..=b'9' => {
            let end = number_end(bytes, pos)?;
            (Token::Number(&src[pos..end]), end - pos)
        }
        b'a'..=b'z' | b'A'..=b'Z' | b'_' => {
            let mut end = pos + 1;
            while matches!(bytes.get(end), Some(b) if b.is_ascii_alphanumeric() || *b == b'_') {
                end += 1;
            }
            let word = &src[pos..end];
            let token = Keyword::from_word(word).map_or(Token::Ident(word), Token::Keyword);
            (token, end - pos)
        }
        _ => {
            // `pos` is on a char boundary: every token above is ASCII.
            let c = src[pos..].chars().next().unwrap_or('\u{FFFD}');
            return Err(ParseError::new(
                pos,
                c.len_utf8(),
                ParseErrorKind::UnexpectedChar(c),
            ));
        }
    };
    Ok(Spanned {
        token,
        start,
        end: start + len,
    })
}

/// End of `DIGITS ('.' DIGITS)? ([eE] [+-]? DIGITS)?` starting at `pos`.
fn number_end(bytes: &[u8], pos: usize) -> Result<usize, ParseError> {
    let digits = |mut i: usize| {
        while matches!(bytes.get(i), Some(b) if b.is_ascii_digit()) {
            i += 1;
        }
        i
    };
    let mut end = digits(pos);
    let bad = |end: usize| ParseError::new(pos, end - pos, ParseErrorKind::InvalidNumber);
    if bytes.get(end) == Some(&b'.') {
        let frac = digits(end + 1);
        if frac == end + 1 {
            return Err(bad(end + 1));
        }
        end = frac;
    }
    if matches!(bytes.get(end), Some(b'e' | b'E')) {
        let mut exp = end + 1;
        if matches!(bytes.get(exp), Some(b'+' | b'-')) {
            exp += 1;
        }
        let exp_end = digits(exp);
        if exp_end == exp {
            return Err(bad(exp));
        }
        end = exp_end;
    }
    if matches!(bytes.get(end), Some(b) if b.is_ascii_alphabetic() || *b == b'_' || *b == b'.') {
        return Err(bad(end + 1));
    }
    Ok(end)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tokens(src: &str) -> heapless::Vec<Token<'_>, 32> {
        let mut out = heapless::Vec::new();
        let mut pos = 0;
        loop {
            let t = next_token(src, pos).unwrap();
            out.push(t.token).unwrap();
            if t.token == Token::Eof {
                return out;
            }
            pos = t.end;
        }
    }

    #[test]
    fn operators_words_and_comments() {
        let t = tokens("G[0,inf] # comment\n x->y && !z || 1.5e-3*w <= 2");
        assert_eq!(
            &t[..],
            &[
                Token::Keyword(Keyword::Always),
                Token::LBracket,
                Token::Number("0"),
                Token::Comma,
                Token::Keyword(Keyword::Inf),
                Token::RBracket,
                Token::Ident("x"),
                Token::Arrow,
                Token::Ident("y"),
                Token::And,
                Token::Not,
                Token::Ident("z"),
                Token::Or,
                Token::Number("1.5e-3"),
                Token::Star,
                Token::Ident("w"),
                Token::LessEqual,
                Token::Number("2"),
                Token::Eof,
            ]
        );
    }

    #[test]
    fn malformed_numbers_are_positioned() {
        for (src, offset) in [("x > 2.", 4), ("x > 1e", 4), ("x > 1e+", 4), ("x > 3x", 4)] {
            let mut pos = 0;
            let err = loop {
                match next_token(src, pos) {
                    Ok(t) => pos = t.end,
                    Err(e) => break e,
                }
            };
            assert_eq!(err.offset, offset, "{src}");
            assert_eq!(err.kind, ParseErrorKind::InvalidNumber, "{src}");
        }
    }

    #[test]
    fn non_ascii_is_an_error_not_a_panic() {
        let err = next_token("x > 0 ∧ y", 6).unwrap_err();
        assert_eq!(err.kind, ParseErrorKind::UnexpectedChar('∧'));
        assert_eq!((err.offset, err.len), (6, 3));
    }
}
